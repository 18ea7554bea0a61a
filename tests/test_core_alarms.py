"""The alarm system (tank_alarms), pure: ISA-18.2's states, the operator's commands, the KPIs.

Truth for the states is the standard's state diagram (ISA-18.2 figure 5, as
tank_alarms.machine's docstring states it), written out here transition by transition; for the
KPIs, event lists whose counts are known by construction. The line's alarms on the shipped
scenarios are in tests/test_core_alarm_scenarios.py.
"""
import copy
import json
from pathlib import Path

import pytest

from tank_alarms.commands import CommandRefused, MAX_SHELVE_MIN, parse_alarm_command
from tank_alarms.doc import markdown
from tank_alarms.kpi import alarm_kpis, alarms_report, within_guideline
from tank_alarms.line_alarms import announced_fallback, bottleneck, LineAlarms, tank_of_node
from tank_alarms.machine import Alarm, REST_STATE
from tank_alarms.samples import AlarmInbox, CONDITIONS_WAIT_SAMPLES, judge_ready
from tank_alarms.table import (ACKNOWLEDGED, ALARM_TABLE, BY_KIND, DEVIATION, KINDS, LATCHED,
                               LEVEL_HH, NORMAL, OUT_OF_SERVICE, PRIORITIES,
                               RTN_UNACKNOWLEDGED, SHELVED, STATES, SUPPRESSED,
                               TRANSMITTER_BAD, UNACKNOWLEDGED)
from tank_msgs_py import codec, contract
from tank_msgs_py.conditions import Conditions
from tank_msgs_py.sync import APPLIED, CONDITIONS, LEVELS
from tank_plant.model import LineParams

DT_S = 10.0
PARAMS = LineParams()


def test_the_table_has_the_kinds_states_and_texts_of_the_issue():
    assert KINDS == ('level_hh', 'level_h', 'level_l', 'level_ll', 'deviation',
                     'overflow_predicted', 'dry_predicted', 'transmitter_bad', 'tpm_moved',
                     'node_lost', 'mpc_fallback', 'command_refused')
    assert STATES == ('normal', 'unacknowledged', 'acknowledged', 'rtn_unacknowledged',
                      'latched', 'shelved', 'suppressed', 'out_of_service')
    for row in ALARM_TABLE:
        assert row.priority in PRIORITIES, row.kind
        assert row.consequence and row.response and row.watches, row.kind
        assert row.on_delay_samples >= 0 and row.off_delay_samples >= 0, row.kind
        assert row.deadband >= 0.0, row.kind


def steps(alarm, values, t0_s=0.0, suppressed=()):
    """Feed ``values`` one per sample; the states after each (and every event)."""
    states, events = [], []
    for k, value in enumerate(values):
        t_s = t0_s + k * DT_S
        events += alarm.update(t_s, value, f'value {value}', suppressed=k in suppressed)
        states.append(alarm.state)
    return states, events


def level_hh():     # latching, no on delay, 2 samples off delay, deadband 0.02 (fraction)
    return Alarm(BY_KIND[LEVEL_HH], 1, 1)


def deviation():    # not latching, 3 samples on and off delay, limit 0.5 m, deadband 0.1 m
    return Alarm(BY_KIND[DEVIATION], 1, 1)


def test_on_delay_off_delay_and_deadband():
    alarm = deviation()
    # 0.6 m for 3 samples: still waiting (on delay 3: the 4th sample in a row annunciates).
    states, _ = steps(alarm, [0.6, 0.6, 0.6, 0.6])
    assert states == [NORMAL, NORMAL, NORMAL, UNACKNOWLEDGED]
    # Inside the limit but not by the deadband (0.45 > 0.5 - 0.1): the alarm stays.
    states, _ = steps(alarm, [0.45] * 6, t0_s=40.0)
    assert states == [UNACKNOWLEDGED] * 6
    # Back by the deadband: off after the off delay (3 samples, the 4th clears).
    states, _ = steps(alarm, [0.3] * 4, t0_s=100.0)
    assert states == [UNACKNOWLEDGED] * 3 + [RTN_UNACKNOWLEDGED]


def test_a_value_that_crosses_its_limit_every_sample_does_not_chatter():
    alarm = deviation()
    _, events = steps(alarm, [0.55, 0.45] * 30 + [0.7] * 4 + [0.45, 0.55] * 30)
    announced = [e for e in events if e['state'] == UNACKNOWLEDGED]
    assert len(announced) == 1, events


@pytest.mark.parametrize('script, expected', [
    # (condition per sample, or an operator verb) -> the states after each step
    (['on', 'ack', 'off'], [UNACKNOWLEDGED, ACKNOWLEDGED, NORMAL]),
    (['on', 'off', 'ack'], [UNACKNOWLEDGED, RTN_UNACKNOWLEDGED, NORMAL]),
    (['on', 'off', 'on'], [UNACKNOWLEDGED, RTN_UNACKNOWLEDGED, UNACKNOWLEDGED]),
    (['on', 'ack', 'on', 'off'], [UNACKNOWLEDGED, ACKNOWLEDGED, ACKNOWLEDGED, NORMAL]),
], ids=['ack_then_clear', 'clear_then_ack', 'back_before_ack', 'acked_stays_acked'])
def test_isa_states_of_a_non_latching_alarm(script, expected):
    row = BY_KIND[TRANSMITTER_BAD]          # a condition: on delay 1, off delay 3
    alarm = Alarm(row, 1, 1)
    states, t_s = [], 0.0
    for step in script:
        if step == 'ack':
            alarm.acknowledge(t_s, 'ana')
        else:
            for _ in range((row.on_delay_samples if step == 'on' else row.off_delay_samples)
                           + 1):
                t_s += DT_S
                alarm.update(t_s, step == 'on')
        states.append(alarm.state)
    assert states == expected


def test_a_latched_alarm_stays_until_reset_acknowledged_or_not():
    for ack_first in (False, True):
        alarm = level_hh()
        steps(alarm, [0.95])
        assert alarm.state == UNACKNOWLEDGED
        if ack_first:
            alarm.acknowledge(10.0, 'ana')
            assert alarm.state == ACKNOWLEDGED
        states, _ = steps(alarm, [0.5] * 5, t0_s=20.0)
        assert states[-1] == LATCHED, (ack_first, states)
        events = alarm.acknowledge(80.0, 'ana')
        assert alarm.state == NORMAL and events[-1]['by'] == 'ana'
        assert 'acknowledged by ana' in events[-1]['text']


def test_nothing_to_acknowledge_is_refused_and_changes_nothing():
    alarm = deviation()
    before = alarm.state_dict()
    with pytest.raises(ValueError, match='normal: nothing to acknowledge'):
        alarm.acknowledge(0.0, 'ana')
    assert alarm.state_dict() == before


def test_shelving_hides_the_alarm_until_expiry_then_it_annunciates_again():
    alarm = level_hh()
    steps(alarm, [0.95])
    events = alarm.shelve(10.0, 10.0 + 60.0, 'ana')
    assert alarm.state == SHELVED and events[-1]['by'] == 'ana'
    # Still high while shelved: nothing annunciated; at the expiry it comes back, unacked.
    states, events = steps(alarm, [0.95] * 8, t0_s=20.0)
    assert states[:5] == [SHELVED] * 5 and states[5] == UNACKNOWLEDGED, states
    assert [e['state'] for e in events] == [UNACKNOWLEDGED]
    assert events[0]['text'].startswith('shelving expired'), events
    assert events[0]['t_min'] == pytest.approx(70.0 / 60.0)


def test_a_shelved_alarm_that_cleared_meanwhile_comes_back_normal():
    alarm = level_hh()
    steps(alarm, [0.95])
    alarm.shelve(10.0, 70.0, 'ana')
    states, _ = steps(alarm, [0.5] * 8, t0_s=20.0)
    assert states[-1] == NORMAL, states


def test_unshelve_and_out_of_service_by_hand():
    alarm = level_hh()
    steps(alarm, [0.95])
    alarm.shelve(10.0, 1e9, 'ana')
    alarm.unshelve(20.0, 'bo')
    assert alarm.state == UNACKNOWLEDGED
    alarm.remove_from_service(30.0, 'bo')
    assert alarm.state == OUT_OF_SERVICE
    with pytest.raises(ValueError, match='out of service: return it to service first'):
        alarm.shelve(40.0, 100.0, 'bo')
    states, _ = steps(alarm, [0.5] * 4, t0_s=40.0)
    assert states == [OUT_OF_SERVICE] * 4
    alarm.return_to_service(90.0, 'bo')
    assert alarm.state == NORMAL      # its condition cleared while it was out of service


def test_suppression_by_design_restarts_the_detector():
    alarm = deviation()
    states, events = steps(alarm, [0.9] * 10, suppressed=set(range(0, 5)))
    # Suppressed for 5 samples (its input bad), then judged afresh: 3 samples on delay.
    assert states[:5] == [SUPPRESSED] * 5
    assert states[5:] == [NORMAL] * 3 + [UNACKNOWLEDGED] * 2, states
    assert [e['state'] for e in events] == [SUPPRESSED, NORMAL, UNACKNOWLEDGED]


def test_an_alarm_checkpoint_restores_exactly():
    a = deviation()
    steps(a, [0.6] * 5)
    b = deviation()
    b.restore(json.loads(json.dumps(a.state_dict())))
    assert steps(b, [0.3, 0.3, 0.3, 0.3, 0.7]) == steps(a, [0.3, 0.3, 0.3, 0.3, 0.7])


@pytest.mark.parametrize('text, verb, alarm, minutes', [
    ('ack all by ana', 'ack', 'all', None),
    ('ack level_hh:2 by ana', 'ack', 'level_hh:2', None),
    ('shelve tpm_moved 30 by ana.b', 'shelve', 'tpm_moved', 30.0),
    ('  unshelve   tpm_moved by ana  ', 'unshelve', 'tpm_moved', None),
    ('out_of_service node_lost:src_tank_2 by ana', 'out_of_service', 'node_lost:src_tank_2',
     None),
    ('in_service deviation:1 by ana', 'in_service', 'deviation:1', None),
])
def test_alarm_commands_parse(text, verb, alarm, minutes):
    command = parse_alarm_command(text)
    assert (command.verb, command.alarm, command.minutes) == (verb, alarm, minutes)


@pytest.mark.parametrize('text, reason', [
    ('ack all', 'who sends it: by NAME'),
    ('ack tpm_moved by', 'who sends it: by NAME'),
    ('silence tpm_moved by ana', "unknown verb 'silence'"),
    ('shelve all 10 by ana', 'only ack takes all'),
    ('shelve tpm_moved by ana', 'shelve takes MINUTES'),
    ('shelve tpm_moved ten by ana', "'ten' is not a number of minutes"),
    ('shelve tpm_moved nan by ana', f'0 < MINUTES <= {MAX_SHELVE_MIN:g}'),
    ('shelve tpm_moved 0 by ana', f'0 < MINUTES <= {MAX_SHELVE_MIN:g}'),
    ('shelve tpm_moved 481 by ana', f'0 < MINUTES <= {MAX_SHELVE_MIN:g}'),
    ('ack tpm_moved now by ana', "ack takes no 'now'"),
    ('ack tpm_moved by ana;rm', "the sender 'ana;rm' is not a name"),
    ('', 'who sends it'),
])
def test_malformed_alarm_commands_are_refused_with_their_reason(text, reason):
    with pytest.raises(CommandRefused, match=reason.replace('(', r'\(').replace(')', r'\)')):
        parse_alarm_command(text)


def line_with_a_high_level():
    """A line whose tank 3 reads 7.5 m (above HH 7.2 m): level_hh:3, level_h:3 and
    deviation:3 annunciate."""
    alarms = LineAlarms(PARAMS, DT_S)
    conditions = Conditions.nominal(PARAMS, contract.Structure.SRC_TRACKING)
    flows = PARAMS.nominal_flows()
    for k in range(6):
        alarms.sample(k * DT_S, [4.0, 4.0, 7.5], flows, conditions)
    return alarms


def test_a_line_checkpoint_leaves_out_the_alarms_at_rest_and_restores_exactly():
    """Saved every sample: only the alarms off rest (and the nodes' own) are in it, and a
    line restored from it, fresh or used, has every alarm's state and goes on the same."""
    assert Alarm(BY_KIND[DEVIATION], 1, 1).state_dict() == REST_STATE
    alarms = line_with_a_high_level()
    alarms.health({'src_tank_1': contract.OK, 'src_tank_2': contract.OK})
    saved = json.loads(json.dumps(alarms.state()))
    assert {'level_hh:3', 'level_h:3', 'deviation:3', 'node_lost:src_tank_1',
            'node_lost:src_tank_2'} <= set(saved['alarms'])
    assert len(saved['alarms']) < len(alarms.alarms) / 2, sorted(saved['alarms'])
    fresh, used = LineAlarms(PARAMS, DT_S), line_with_a_high_level()
    used.restore(json.loads(json.dumps(LineAlarms(PARAMS, DT_S).state())))   # back to rest
    assert every_state(used) == every_state(LineAlarms(PARAMS, DT_S))
    used.restore(saved)
    fresh.restore(saved)
    conditions = Conditions.nominal(PARAMS, contract.Structure.SRC_TRACKING)
    assert every_state(fresh) == every_state(used) == every_state(alarms)
    for line in (alarms, fresh, used):
        line.sample(6 * DT_S, [4.0, 4.0, 4.0], PARAMS.nominal_flows(), conditions)
    assert every_state(fresh) == every_state(used) == every_state(alarms)
    assert fresh.state() == alarms.state()


def every_state(line):
    return {name: a.state_dict() for name, a in line.alarms.items()}


def test_line_alarms_list_the_most_urgent_first():
    listed = line_with_a_high_level().active()
    assert [a['id'] for a in listed] == ['level_hh:3', 'level_h:3', 'deviation:3']
    assert [a['priority'] for a in listed] == ['high', 'medium', 'low']
    assert all(a['state'] == UNACKNOWLEDGED and a['tank'] == 3 for a in listed)


@pytest.mark.parametrize('text, reason', [
    ('ack level_hh:9 by ana', "no alarm 'level_hh:9' on this line"),
    ('ack level_ll:3 by ana', 'level_ll:3 is normal: nothing to acknowledge'),
    ('unshelve level_hh:3 by ana', 'level_hh:3 is not shelved'),
    ('in_service level_hh:3 by ana', 'level_hh:3 is in service'),
    ('ack all', 'who sends it'),
])
def test_a_refused_line_command_changes_nothing(text, reason):
    alarms = line_with_a_high_level()
    before = copy.deepcopy(alarms.state())
    with pytest.raises(CommandRefused, match=reason):
        alarms.command(text)
    assert alarms.state() == before


def test_ack_all_acknowledges_every_waiting_alarm_with_its_sender():
    alarms = line_with_a_high_level()
    events = alarms.command('ack all by ana')
    assert sorted(e['id'] for e in events) == ['deviation:3', 'level_h:3', 'level_hh:3']
    assert all(e['state'] == ACKNOWLEDGED and e['by'] == 'ana' for e in events)
    with pytest.raises(CommandRefused, match='no alarm waits for an acknowledgement'):
        alarms.command('ack all by ana')


def test_nodes_count_as_lost_only_after_they_were_up():
    alarms = LineAlarms(PARAMS, DT_S)
    assert alarms.health({'src_tank_2': contract.STALE}, {'src_tank_2': 'not heard yet'}) == []
    assert alarms.health({'src_tank_2': contract.OK}) == []
    events = alarms.health({'src_tank_2': contract.STALE}, {'src_tank_2': 'no heartbeat'})
    assert [(e['id'], e['tank'], e['state']) for e in events] == [
        ('node_lost:src_tank_2', 2, UNACKNOWLEDGED)]
    assert 'no heartbeat' in events[0]['text']
    assert tank_of_node('src_tank_2_standby') == 2 and tank_of_node('plant') is None


def test_the_alarm_nodes_heartbeat_warns_while_a_high_alarm_waits():
    alarms = line_with_a_high_level()
    level, message, values = alarms.status()
    assert (level, values['listed'], values['unacknowledged']) == (contract.WARN, 3, 3), message
    alarms.command('ack level_hh:3 by ana')
    level, message, values = alarms.status()
    assert (level, values['listed'], values['unacknowledged']) == (contract.OK, 3, 2), message


def test_refused_commands_are_alarms_but_not_the_alarm_nodes_own_verdicts():
    alarms = LineAlarms(PARAMS, DT_S)
    assert alarms.command_verdict(contract.CMD_LEAK, True, 'leak 2 at 50 kg/min') == []
    assert alarms.command_verdict(contract.CMD_ALARM, False, 'no alarm x') == []
    events = alarms.command_verdict(contract.CMD_LEAK, False, 'tank 7 outside 1..3')
    assert [(e['id'], e['state']) for e in events] == [('command_refused', UNACKNOWLEDGED)]
    assert events[0]['text'] == f'command on {contract.CMD_LEAK} refused: tank 7 outside 1..3'


def test_a_fallback_announcement_is_stamped_with_the_sample_it_applies_from():
    text = json.dumps({'t_s': 120, 'structure': 'src_tracking', 'reason': 'MPC lost'})
    assert announced_fallback(text) == (120.0, 'MPC lost: switching to src_tracking')
    for t_s in (None, -10.0, float('nan'), '120'):
        bad = json.dumps({'t_s': t_s, 'structure': 'src_tracking', 'reason': 'MPC lost'})
        with pytest.raises(codec.InvalidMessage, match='is not a stamp'):
            announced_fallback(bad)
    with pytest.raises(codec.InvalidMessage, match='expected a JSON object'):
        announced_fallback('{"t_s": 120}')


def test_every_sample_is_judged_in_order_and_overdue_conditions_lose_the_supervisor():
    alarms, inbox = LineAlarms(PARAMS, DT_S), AlarmInbox(DT_S)
    conditions = Conditions.nominal(PARAMS, contract.Structure.SRC_TRACKING)
    levels, flows = PARAMS.nominal_levels(), PARAMS.nominal_flows()

    def add(k, *parts):
        for part in parts:
            inbox.add(part, k * DT_S, {LEVELS: levels, APPLIED: flows,
                                       CONDITIONS: conditions}[part])

    assert judge_ready(alarms, inbox) == (0, [])
    add(0, CONDITIONS, APPLIED)
    assert judge_ready(alarms, inbox) == (0, [])           # its levels not in yet
    add(0, LEVELS)
    assert judge_ready(alarms, inbox) == (1, []) and alarms.last_t_s == 0.0
    add(0, LEVELS)                                          # judged already: dropped
    # Sample 1's flows never come (a restarted plant): passed over once sample 2 is complete.
    add(1, LEVELS, CONDITIONS)
    assert judge_ready(alarms, inbox) == (0, [])
    add(2, APPLIED, LEVELS, CONDITIONS)
    assert judge_ready(alarms, inbox) == (1, []) and alarms.last_t_s == 2 * DT_S
    # Sample 3's conditions never come: judged with those in force once
    # CONDITIONS_WAIT_SAMPLES later samples have their plant parts; the supervisor is lost.
    add(3, LEVELS, APPLIED)
    for k in range(4, 4 + CONDITIONS_WAIT_SAMPLES):
        assert judge_ready(alarms, inbox) == (0, [])
        add(k, LEVELS, APPLIED)
    judged, events = judge_ready(alarms, inbox)
    assert (judged, inbox.supervisor_lost) == (1, True)
    assert [(e['id'], e['state'], e['t_min']) for e in events] == [
        ('node_lost:supervisor', UNACKNOWLEDGED, 3 * DT_S / 60.0)]
    assert 'no conditions' in events[0]['text']
    # Its conditions again: the rest is judged, the supervisor back.
    for k in range(4, 4 + CONDITIONS_WAIT_SAMPLES):
        add(k, CONDITIONS)
    judged, events = judge_ready(alarms, inbox)
    assert (judged, inbox.supervisor_lost) == (CONDITIONS_WAIT_SAMPLES, False)
    assert [(e['id'], e['state']) for e in events] == [
        ('node_lost:supervisor', RTN_UNACKNOWLEDGED)]


def test_the_bottleneck_is_the_flow_of_least_capacity():
    nominal = Conditions.nominal(PARAMS)
    assert bottleneck(nominal) == 0                     # the TPM setpoint, 4500 kg/min
    plugged = Conditions((9000.0, 9000.0, 9000.0, 3500.0), 4500.0, (4.0,) * 3)
    assert bottleneck(plugged) == 3
    assert bottleneck(Conditions((9000.0, 2250.0, 9000.0, 3500.0), 4500.0, (4.0,) * 3)) == 1


def announce(t_min, name='a', priority='low'):
    return {'t_min': t_min, 'id': name, 'kind': 'deviation', 'tank': 1, 'priority': priority,
            'state': UNACKNOWLEDGED}


def clear(t_min, name='a'):
    return dict(announce(t_min, name), state=NORMAL)


def test_kpis_count_periods_floods_chattering_and_priorities():
    events = ([announce(1.0 + 0.1 * j, f'x{j}') for j in range(11)]      # a flood in 0..10
              + [announce(25.0, 'c'), clear(25.1, 'c'), announce(25.3, 'c'), clear(25.4, 'c'),
                 announce(25.8, 'c')]                                   # 3 in 0.8 min
              + [announce(45.0, 'h', 'high')])
    kpis = alarm_kpis(events, 60.0)
    assert kpis['annunciations'] == 15
    assert kpis['per_10min_mean'] == pytest.approx(15 / 6)
    assert kpis['per_10min_peak'] == 11
    assert kpis['flood_time_fraction'] == pytest.approx(1 / 6)
    assert kpis['chattering'] == ['c']
    assert kpis['priority_mix'] == pytest.approx({'low': 14 / 15, 'medium': 0.0,
                                                  'high': 1 / 15})
    broken = within_guideline(kpis)
    assert any('flood' in b for b in broken) and any('chattering: c' in b for b in broken)


def test_stale_is_standing_for_more_than_a_day():
    events = [announce(0.0, 'long'), announce(10.0, 'short'), clear(20.0, 'short')]
    assert alarm_kpis(events, 24 * 60.0 + 5.0)['stale'] == ['long']
    assert alarm_kpis(events, 24 * 60.0 - 5.0)['stale'] == []


def test_the_report_has_the_alarms_and_the_kpis_side_by_side():
    report = alarms_report([announce(1.0)], 30.0)
    assert report['alarms'][0]['state'] == UNACKNOWLEDGED
    for key in ('per_10min_mean', 'per_10min_peak', 'flood_time_fraction', 'chattering',
                'stale', 'priority_mix', 'guideline'):
        assert key in report, key
    assert report['guideline'] == []


def test_the_alarm_doc_is_the_table():
    doc = Path(__file__).resolve().parent.parent / 'docs' / 'alarms.md'
    assert doc.read_text() == markdown(), 'regenerate: python -m tank_alarms.doc --write ' \
        'docs/alarms.md'
