"""Scenario files (tank_plant.scenario): shipped scenarios, refusal of malformed files, timing.

Source of truth: the scenario format documented in tank_plant/scenario.py and docs/design.md §4
("scenarios are data"), the report's cases (q1 plug to 2250, q3 plug to 3500), and the line's
physical ranges (flow index 0..N, flows 0..9000 kg/min, level setpoints inside the tank).
"""
import math

from numpy.testing import assert_allclose
import pytest

from tank_plant.model import LineParams
from tank_plant.scenario import (available_scenarios, Conditions, Event, load_scenario,
                                 parse_scenario, sample_times, Scenario, ScenarioError,
                                 ScenarioPlayer)

#: The scenarios docs/design.md §4 asks for, with their final operating conditions (from the
#: scenario descriptions): flow maxima changed {index: value} and the TPM setpoint.
SHIPPED = {
    'q1_plug': ({1: 2250.0}, 4500.0),
    'q3_plug': ({3: 3500.0}, 4500.0),
    'plug_cleared': ({3: 9000.0}, 4500.0),
    'moving_bottleneck': ({1: 9000.0, 3: 9000.0}, 4500.0),
    'throughput_up': ({}, 6000.0),
    'two_plugs': ({1: 4000.0, 3: 3500.0}, 4500.0),
}


def test_the_designed_scenarios_are_shipped():
    missing = set(SHIPPED) - set(available_scenarios())
    assert not missing, f'scenarios named in docs/design.md are not shipped: {sorted(missing)}'


@pytest.mark.parametrize('n', [3, 5])
@pytest.mark.parametrize('name', sorted(set(available_scenarios()) | set(SHIPPED)))
def test_every_shipped_scenario_loads(name, n):
    params = LineParams(n_tanks=n)
    scenario = load_scenario(name, params)
    assert scenario.name == name
    assert scenario.events, f'{name} has no events'
    times = [e.t_min for e in scenario.events]
    assert times == sorted(times) and times[0] >= 0.0
    if name in SHIPPED:
        # Final conditions, folded by hand from the events.
        maxima, tpm = [9000.0] * (n + 1), 4500.0
        for e in scenario.events:
            if e.kind == 'flow_max':
                maxima[e.target] = e.value
            elif e.kind == 'tpm_setpoint':
                tpm = e.value
        changed, tpm_expected = SHIPPED[name]
        expected = [changed.get(j, 9000.0) for j in range(n + 1)]
        assert_allclose(maxima + [tpm], expected + [tpm_expected], rtol=0,
                        err_msg=f'final conditions of {name} differ from its description')


def test_report_cases_plug_at_10_min():
    params = LineParams()
    assert load_scenario('q1_plug', params).events == (Event(10.0, 'flow_max', 1, 2250.0),)
    assert load_scenario('q3_plug', params).events == (Event(10.0, 'flow_max', 3, 3500.0),)


def test_load_by_path(tmp_path):
    path = tmp_path / 'mine.yaml'
    path.write_text('events:\n  - {t_min: 5, kind: tpm_setpoint, value: 3000}\n')
    scenario = load_scenario(str(path), LineParams())
    assert scenario.name == 'mine' and scenario.events == (Event(5.0, 'tpm_setpoint', None,
                                                                 3000.0),)


# (file text, text the message must contain besides the file name) for N = 3.
MALFORMED = {
    'unknown_kind': ('events:\n  - {t_min: 10, kind: plug, target: 3, value: 3500}\n',
                     ['event 0', 'plug']),
    'negative_time': ('events:\n  - {t_min: 10, kind: flow_max, target: 3, value: 3500}\n'
                      '  - {t_min: -1, kind: flow_max, target: 3, value: 3500}\n',
                      ['event 1', 't_min']),
    'time_not_a_number': ('events:\n  - {t_min: soon, kind: flow_max, target: 3, value: 1}\n',
                          ['event 0', 't_min']),
    'flow_index_above_n': ('events:\n  - {t_min: 10, kind: flow_max, target: 4, value: 3500}\n',
                           ['event 0', 'flow index 4']),
    'flow_index_negative': ('events:\n  - {t_min: 1, kind: flow_max, target: -1, value: 3500}\n',
                            ['event 0', 'flow index -1']),
    'flow_index_missing': ('events:\n  - {t_min: 1, kind: flow_max, value: 3500}\n',
                           ['event 0', 'flow index']),
    'value_string': ('events:\n  - {t_min: 10, kind: flow_max, target: 3, value: lots}\n',
                     ['event 0', 'lots']),
    'value_bool': ('events:\n  - {t_min: 10, kind: flow_max, target: 3, value: true}\n',
                   ['event 0', 'True']),
    'value_nan': ('events:\n  - {t_min: 10, kind: flow_max, target: 3, value: .nan}\n',
                  ['event 0', 'nan']),
    'value_missing': ('events:\n  - {t_min: 10, kind: tpm_setpoint}\n', ['event 0', 'None']),
    'flow_above_pipe': ('events:\n  - {t_min: 10, kind: flow_max, target: 3, value: 9500}\n',
                        ['event 0', '9500']),
    'tpm_negative': ('events:\n  - {t_min: 10, kind: tpm_setpoint, value: -5}\n',
                     ['event 0', '-5']),
    'level_above_tank': ('events:\n  - {t_min: 10, kind: level_setpoint, target: 2, value: 8.5}\n',
                         ['event 0', 'level setpoint 8.5']),
    'level_negative': ('events:\n  - {t_min: 10, kind: level_setpoint, target: 2, value: -1}\n',
                       ['event 0', 'level setpoint -1']),
    'level_tank_0': ('events:\n  - {t_min: 10, kind: level_setpoint, target: 0, value: 4}\n',
                     ['event 0', 'tank 0']),
    'unknown_field': ('events:\n  - {t_min: 10, kind: flow_max, target: 3, value: 1, why: x}\n',
                      ['event 0', 'why']),
    'event_not_a_mapping': ('events:\n  - 10\n', ['event 0']),
    'not_yaml': ('events: [ {t_min: 10, kind: flow_max\n', ['YAML']),
    'missing_events': ('name: nothing\nduration_min: 300\n', ['events']),
    'events_not_a_list': ('events: {t_min: 10}\n', ['events']),
    'not_a_mapping': ('- just\n- a list\n', ['events']),
    'empty_file': ('', ['events']),
    'duration_negative': ('duration_min: -3\nevents: []\n', ['duration_min']),
    'duration_string': ('duration_min: long\nevents: []\n', ['duration_min']),
}


@pytest.mark.parametrize('case', sorted(MALFORMED))
def test_malformed_file_is_refused_naming_file_and_entry(tmp_path, case):
    text, fragments = MALFORMED[case]
    path = tmp_path / f'{case}.yaml'
    path.write_text(text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(str(path), LineParams(n_tanks=3))
    message = str(info.value)
    assert str(path) in message, f'message does not name the file: {message}'
    for fragment in fragments:
        assert fragment in message, f'message does not name {fragment!r}: {message}'


@pytest.mark.parametrize('text', [
    pytest.param('events: []\nduraton_min: 100\n'),
    pytest.param('name: x\nevents: []\nevent: [{t_min: 1, kind: tpm_setpoint, value: 1}]\n'),
])
def test_unknown_top_level_field_is_refused(tmp_path, text):
    path = tmp_path / 'typo.yaml'
    path.write_text(text)
    with pytest.raises(ScenarioError, match='typo.yaml'):
        load_scenario(str(path), LineParams())


def test_flow_index_n_is_valid_for_n_5_but_not_for_n_3(tmp_path):
    path = tmp_path / 'outlet5.yaml'
    path.write_text('events:\n  - {t_min: 10, kind: flow_max, target: 5, value: 3500}\n')
    assert load_scenario(str(path), LineParams(n_tanks=5)).events[0].target == 5
    with pytest.raises(ScenarioError, match='flow index 5'):
        load_scenario(str(path), LineParams(n_tanks=3))


def test_unknown_scenario_name_is_refused_naming_it():
    with pytest.raises(ScenarioError, match='no_such_scenario'):
        load_scenario('no_such_scenario', LineParams())
    with pytest.raises(ScenarioError, match='missing.yaml'):
        load_scenario('/nonexistent/missing.yaml', LineParams())


# ----------------------------------------------------------------------------------------
# ScenarioPlayer: events fire at the first sample at or after their time
# ----------------------------------------------------------------------------------------

def _fire_samples(event_times, dt, duration):
    events = tuple(Event(t, 'tpm_setpoint', None, 1000.0 + j) for j, t in enumerate(event_times))
    player = ScenarioPlayer(Scenario('s', events))
    fired = {}
    for k, t in enumerate(sample_times(duration, dt)):
        for event in player.due(t):
            fired[event.t_min] = k
    return fired


@pytest.mark.parametrize('t_event, dt, k_expected', [
    (10.0, 10.0 / 60.0, 60),          # exactly on a sample (10 min with 10 s samples)
    (0.0, 10.0 / 60.0, 0),            # at the start
    (0.25, 10.0 / 60.0, 2),           # between samples 1 (0.1667) and 2 (0.3333)
    (0.3, 0.1, 3),                    # 3 * 0.1 = 0.30000000000000004 in floats
    (0.7, 0.1, 7),                    # 7 * 0.1 = 0.7000000000000001
    (2.9, 0.1, 29),
    (5.8, 0.1, 58),                   # 58 * 0.1 = 5.800000000000001
    (0.6, 0.2, 3),                    # 3 * 0.2 = 0.6000000000000001
    (0.9, 0.3, 3),                    # 3 * 0.3 = 0.8999999999999999: still sample 3
    (5.4, 0.3, 18),                   # 18 * 0.3 = 5.3999999999999995
    (0.95, 0.3, 4),                   # between samples 3 and 4
    (200.0, 10.0 / 60.0, 1200),
    (299.99, 10.0 / 60.0, 1800),
])
def test_player_fires_at_first_sample_at_or_after_event(t_event, dt, k_expected):
    fired = _fire_samples([t_event], dt, 300.0)
    assert fired == {t_event: k_expected}


def test_player_fires_each_event_once_in_file_order_and_applies_them():
    params = LineParams()
    scenario = parse_scenario({'events': [
        {'t_min': 10, 'kind': 'flow_max', 'target': 3, 'value': 3500},
        {'t_min': 10, 'kind': 'flow_max', 'target': 3, 'value': 3000},    # same time: later wins
        {'t_min': 1, 'kind': 'level_setpoint', 'target': 2, 'value': 5.0},
        {'t_min': 20, 'kind': 'structure', 'value': 'src_tracking'},
        {'t_min': 20, 'kind': 'tpm_setpoint', 'value': 4000},
    ]}, params)
    player = ScenarioPlayer(scenario)
    assert player.first_event_min == 1.0
    conditions = Conditions.nominal(params, 'src')
    log = []
    for t in sample_times(30.0, 0.5):
        conditions, fired = player.advance(conditions, t)
        log += [(t, e.kind, e.value) for e in fired]
    assert log == [(1.0, 'level_setpoint', 5.0), (10.0, 'flow_max', 3500.0),
                   (10.0, 'flow_max', 3000.0), (20.0, 'structure', 'src_tracking'),
                   (20.0, 'tpm_setpoint', 4000.0)]
    assert conditions == Conditions((9000.0, 9000.0, 9000.0, 3000.0), 4000.0, (4.0, 5.0, 4.0),
                                    'src_tracking')
    assert_allclose(conditions.capacity_kg_min, 3000.0, rtol=0,
                    err_msg='capacity = min(maxima, TPM setpoint)')


def test_sample_times_are_k_dt():
    times = sample_times(1.0, 1.0 / 6.0)
    assert len(times) == 7
    assert_allclose(times, [k / 6.0 for k in range(7)], rtol=1e-15, atol=0,
                    err_msg='sample times')
    assert times[3] == 3 * (1.0 / 6.0)
    assert not any(math.isnan(t) for t in times)
