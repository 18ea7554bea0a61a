"""What a Foxglove client may publish through the bridge (tank_foxglove.client_publish), and
the layout shipped in docs/ (tank_foxglove.layout).

Only the operator commands are accepted, and each is checked exactly as the supervisor checks
its topic: the same codec function, so the same values pass and the same reasons refuse.
"""
import json
import math
from pathlib import Path
import re

import pytest

from tank_foxglove.client_publish import accept_channel, check_command, ClientChannels, \
    COMMANDS, Refused
from tank_alarms.commands import CommandRefused, parse_alarm_command
from tank_foxglove.layout import layout, layout_json
from tank_msgs_py import codec, command_codec, contract
from tank_plant.model import LineParams

ROOT = Path(__file__).resolve().parent.parent

LIMITS = codec.LineLimits.of(LineParams(n_tanks=3))
SUPERVISOR_CHECKS = {
    contract.CMD_STRUCTURE: lambda data: codec.parse_structure(data),
    contract.CMD_FLOW_MAX: lambda data: command_codec.parse_cmd_flow_max(data, LIMITS),
    contract.CMD_LEAK: lambda data: command_codec.parse_cmd_leak(data, LIMITS),
    contract.CMD_SENSOR: lambda data: command_codec.parse_cmd_sensor(data, LIMITS),
    contract.CMD_TPM_SETPOINT: lambda data: command_codec.parse_cmd_tpm_setpoint(data, LIMITS),
    contract.CMD_LEVEL_SETPOINT: lambda data: command_codec.parse_cmd_level_setpoint(data, LIMITS),
    contract.CMD_START: lambda data: None,     # the plant starts on any Empty
    contract.CMD_DRIVE: command_codec.parse_cmd_drive,   # stations and MPC check it
    contract.CMD_ALARM: lambda data: alarm_check(data),             # the alarm node's parse
}


def alarm_check(data):
    try:
        parse_alarm_command(data)
    except CommandRefused as exc:
        raise codec.InvalidMessage(f'{contract.CMD_ALARM}: {exc}') from None


def test_the_commands_are_the_cmd_topics():
    cmd_topics = {t.name for t in contract.TOPICS if t.name.startswith('/tank_line/cmd/')}
    assert set(COMMANDS) == cmd_topics
    assert set(COMMANDS) == set(SUPERVISOR_CHECKS)


@pytest.mark.parametrize('topic', list(COMMANDS))
@pytest.mark.parametrize('encoding', ['json', 'cdr'])
def test_a_command_channel_is_accepted_with_its_type(topic, encoding):
    type_name = contract.find_topic(topic).type
    short = type_name.replace('/msg/', '/')
    for schema_name in (type_name, short, ''):
        channel = accept_channel(topic, encoding, schema_name)
        assert (channel.topic, channel.type_name, channel.encoding) == (
            topic, type_name, encoding)


@pytest.mark.parametrize('topic', [t.name for t in contract.TOPICS if t.name not in COMMANDS]
                         + [contract.tank_topic(2), '/chatter'])
def test_every_other_topic_is_refused(topic):
    with pytest.raises(Refused, match=f'client publish on {topic} refused: only the operator'):
        accept_channel(topic, 'json', '')


@pytest.mark.parametrize('schema_name, encoding, reason', [
    ('std_msgs/msg/Float64', 'json', 'schema std_msgs/msg/Float64 is not the topic'),
    ('not a type', 'json', 'schema not a type is not the topic'),
    (contract.FLOAT64_MULTI_ARRAY, 'protobuf', "encoding 'protobuf' is not one of json, cdr"),
])
def test_a_wrong_schema_or_encoding_is_refused(schema_name, encoding, reason):
    with pytest.raises(Refused, match=reason):
        accept_channel(contract.CMD_FLOW_MAX, encoding, schema_name)


CASES = [
    (contract.CMD_STRUCTURE, 'src_tracking', 'structure src_tracking'),
    (contract.CMD_STRUCTURE, 'pid', None),
    (contract.CMD_FLOW_MAX, [2.0, 2500.0], 'q2 maximum 2500 kg/min (measured)'),
    (contract.CMD_FLOW_MAX, [2.0, 2500.0, 0.0], 'q2 maximum 2500 kg/min (unmeasured)'),
    (contract.CMD_FLOW_MAX, [2.0, 2500.0, 0.5], None),
    (contract.CMD_FLOW_MAX, [4.0, 2500.0], None),          # q4 on a line of 3 tanks
    (contract.CMD_FLOW_MAX, [1.5, 2500.0], None),
    (contract.CMD_FLOW_MAX, [1.0, -1.0], None),
    (contract.CMD_FLOW_MAX, [1.0, math.nan], None),
    (contract.CMD_FLOW_MAX, [1.0], None),
    (contract.CMD_LEAK, [2.0, 300.0], 'tank 2 leak 300 kg/min'),
    (contract.CMD_LEAK, [0.0, 300.0], None),
    (contract.CMD_LEAK, [2.0, -1.0], None),
    (contract.CMD_TPM_SETPOINT, 6000.0, 'TPM setpoint 6000 kg/min'),
    (contract.CMD_TPM_SETPOINT, 1e5, None),
    (contract.CMD_TPM_SETPOINT, math.inf, None),
    (contract.CMD_LEVEL_SETPOINT, [3.0, 4.5], 'tank 3 level setpoint 4.5 m'),
    (contract.CMD_LEVEL_SETPOINT, [0.0, 4.5], None),
    (contract.CMD_LEVEL_SETPOINT, [1.0, 8.0], None),        # at the top of the tank
    (contract.CMD_START, None, 'start of the line'),
    (contract.CMD_DRIVE, 'src_tank_2', 'drive src_tank_2'),
    (contract.CMD_DRIVE, 'not a node!', None),
    (contract.CMD_ALARM, 'ack all by ana', 'alarm command ack all by ana'),
    (contract.CMD_ALARM, 'shelve tpm_moved 30 by ana', 'alarm command shelve tpm_moved by ana'),
    (contract.CMD_ALARM, 'ack all', None),                  # who sends it?
    (contract.CMD_ALARM, 'shelve tpm_moved 1e9 by ana', None),
]


@pytest.mark.parametrize('topic, data, described', CASES)
def test_a_command_is_checked_as_the_supervisor_checks_it(topic, data, described):
    try:
        SUPERVISOR_CHECKS[topic](data)
    except codec.InvalidMessage as exc:
        assert described is None, f'the supervisor refuses {data}: {exc}'
        with pytest.raises(codec.InvalidMessage) as refused:
            check_command(topic, data, LIMITS)
        assert str(refused.value) == str(exc)
    else:
        assert check_command(topic, data, LIMITS) == described


def test_client_channels_remember_what_was_accepted_per_client():
    channels = ClientChannels()
    plug = channels.advertise(1, 7, contract.CMD_FLOW_MAX, 'json', contract.FLOAT64_MULTI_ARRAY)
    assert channels.lookup(1, 7) == plug
    with pytest.raises(Refused, match='not advertised'):
        channels.lookup(2, 7)                  # another client's channel 7
    with pytest.raises(Refused):
        channels.advertise(1, 8, contract.LEVELS, 'json', contract.FLOAT64_MULTI_ARRAY)
    with pytest.raises(Refused, match=f'channel 8: client publish on {contract.LEVELS} refused'):
        channels.lookup(1, 8)
    channels.unadvertise(1, 7)
    with pytest.raises(Refused, match='not advertised'):
        channels.lookup(1, 7)


# --- the layout in docs/ -------------------------------------------------------------------

FIELDS = {contract.LEVELS: contract.levels_fields, contract.APPLIED_FLOWS: contract.flows_fields,
          contract.TRUE_LEVELS: contract.true_levels_fields,
          contract.APPLIED_MAXIMA: contract.maxima_fields,
          contract.CONDITIONS: contract.conditions_fields}


def panel_ids(node):
    """Every panel id a mosaic tree refers to (tabs included)."""
    if isinstance(node, str):
        return [node]
    return panel_ids(node['first']) + panel_ids(node['second'])


def test_the_shipped_layout_is_the_generated_one():
    shipped = (ROOT / 'docs' / 'foxglove_layout.json').read_text()
    assert shipped == layout_json(3), 'docs/foxglove_layout.json is stale: run ' \
                                      'scripts/make_foxglove_layout.py'


@pytest.mark.parametrize('n_tanks', [1, 3, 5])
def test_every_series_plots_the_field_its_label_names(n_tanks):
    config = layout(n_tanks)['configById']
    paths = [p for c in config.values() for p in c.get('paths', [])]
    assert len(paths) == 3 * n_tanks + 2 * (n_tanks + 1) + 3 + 1
    for path in paths:
        found = re.fullmatch(r'(/[\w/]+)\.data\[(\d+)\]', path['value'])
        assert found, path
        topic, index = found.group(1), int(found.group(2))
        field = FIELDS[topic](n_tanks)[index]
        assert path['label'].split(' ')[0] in (contract.column_name(field), 'structure'), (
            path, field)
    levels = [p['label'] for p in config['Plot!levels']['paths']]
    assert levels[-3:] == [f'h{n_tanks} [m]', f'h{n_tanks}_true [m]', f'h{n_tanks}_sp [m]']


def test_the_layout_shows_every_panel_once_and_publishes_valid_commands():
    doc = layout(3)
    config = doc['configById']
    shown = [i for tab in config[doc['layout']]['tabs'] for i in panel_ids(tab['layout'])]
    assert sorted(shown + [doc['layout']]) == sorted(config)
    publish = [c for key, c in config.items() if key.startswith('Publish!')]
    # Every command has a Publish panel (the alarm command two: acknowledge all, any).
    assert sorted({c['topicName'] for c in publish}) == sorted(COMMANDS)
    for c in publish:
        assert c['datatype'] == contract.find_topic(c['topicName']).type
        check_command(c['topicName'], json.loads(c['value']).get('data'), LIMITS)
    assert config['DiagnosticSummary!health']['topicToRender'] == contract.HEALTH
