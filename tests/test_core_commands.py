"""The operator's commands (tank_plant.commands): one table for the supervisor and the bridge.

Truth: the scenario format. A command asks for the event that the same entry of a scenario
file gives (tank_plant.scenario.parse_event), so a plug commanded with ``ros2 topic pub``
plays as the scenario's plug does. Refusals are the codec's, checked in test_core_foxglove.
"""
import pytest

from tank_msgs_py import codec, contract
from tank_plant.commands import command_event, describe, SUPERVISOR_COMMANDS
from tank_plant.model import LineParams
from tank_plant.scenario import parse_event

PARAMS = LineParams()
LIMITS = codec.LineLimits.of(PARAMS)

CASES = [
    (contract.CMD_STRUCTURE, 'src_tracking', {'kind': 'structure', 'value': 'src_tracking'},
     'structure src_tracking'),
    (contract.CMD_FLOW_MAX, [3.0, 3500.0], {'kind': 'flow_max', 'target': 3, 'value': 3500.0},
     'q3 maximum 3500 kg/min (measured)'),
    (contract.CMD_FLOW_MAX, [1.0, 2250.0, 0.0],
     {'kind': 'flow_max', 'target': 1, 'value': 2250.0, 'measured': False},
     'q1 maximum 2250 kg/min (unmeasured)'),
    (contract.CMD_LEAK, [2.0, 300.0], {'kind': 'leak', 'target': 2, 'value': 300.0},
     'tank 2 leak 300 kg/min'),
    (contract.CMD_SENSOR, '2 stuck 0', {'kind': 'sensor', 'target': 2, 'mode': 'stuck',
                                        'value': 0.0}, 'tank 2 transmitter stuck 0 m'),
    (contract.CMD_SENSOR, '1 frozen', {'kind': 'sensor', 'target': 1, 'mode': 'frozen'},
     'tank 1 transmitter frozen'),
    (contract.CMD_TPM_SETPOINT, 6000.0, {'kind': 'tpm_setpoint', 'value': 6000.0},
     'TPM setpoint 6000 kg/min'),
    (contract.CMD_LEVEL_SETPOINT, [3.0, 4.5],
     {'kind': 'level_setpoint', 'target': 3, 'value': 4.5}, 'tank 3 level setpoint 4.5 m'),
]


def test_every_supervisor_command_is_in_the_table():
    commands = {t.name for t in contract.TOPICS
                if t.name.startswith('/tank_line/cmd/') and 'supervisor' in t.subscribers}
    assert set(SUPERVISOR_COMMANDS) == commands


@pytest.mark.parametrize('topic, data, entry, text', CASES,
                         ids=[f'{c[0].rsplit("/", 1)[1]}-{i}' for i, c in enumerate(CASES)])
def test_a_command_is_the_event_of_the_same_scenario_entry(topic, data, entry, text):
    event = command_event(topic, data, LIMITS)
    assert event == parse_event(dict(entry, t_min=0.0), PARAMS, 'command'), event
    assert describe(event) == text


def test_an_unmeasured_supervisor_makes_a_commanded_plug_unmeasured():
    event = command_event(contract.CMD_FLOW_MAX, [3.0, 3500.0], LIMITS, unmeasured=True)
    assert not event.measured and not event.known_to_controllers
    leak = command_event(contract.CMD_LEAK, [2.0, 300.0], LIMITS, unmeasured=True)
    assert leak == command_event(contract.CMD_LEAK, [2.0, 300.0], LIMITS)


def test_a_refused_command_says_why_and_an_unknown_topic_is_not_a_command():
    with pytest.raises(codec.InvalidMessage, match='tank'):
        command_event(contract.CMD_LEAK, [9.0, 300.0], LIMITS)
    with pytest.raises(KeyError):
        command_event(contract.LEVELS, [0.0, 4.0, 4.0, 4.0], LIMITS)
