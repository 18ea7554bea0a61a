"""The pure fault machinery: the line's health, the fault log and the plant's command timeout."""
import pytest

from tank_msgs_py.codec import DisturbancesMsg
from tank_msgs_py.conditions import Conditions
from tank_msgs_py.contract import (ERROR, HEARTBEAT_FASTEST_S, HEARTBEAT_MISSES,
                                   HEARTBEAT_PERIOD_KEY, HEARTBEAT_UNPACED_S, OK, STALE,
                                   owned_flows, setpoint_owner, Structure, tank_topic,
                                   WARN)
from tank_msgs_py.pace import heartbeat_period_s
from tank_plant.step_gate import StepGate
from tank_sim.faults import FaultLog
from tank_supervisor.health import LineHealth, unmatched_endpoints

DT_S = 10.0
NODES = ('plant', 'src_tank_1', 'src_tank_2', 'src_tank_3', 'mpc')


@pytest.mark.parametrize('first, count, owner', [
    (0, 4, 'mpc'), (0, 2, 'src_tank_1'), (2, 1, 'src_tank_2'), (3, 1, 'src_tank_3'),
    (1, 1, None), (0, 3, None)])
def test_setpoint_messages_name_their_owner_by_layout(first, count, owner):
    assert setpoint_owner(first, count, 3) == owner


@pytest.mark.parametrize('n_tanks', [1, 2, 3, 5])
def test_every_flow_has_one_owner_per_structure(n_tanks):
    """The stations' flows cover q_0..q_N once each; the MPC's are all of them."""
    owned = [j for i in range(1, n_tanks + 1) for j in owned_flows(i, n_tanks)]
    assert owned == list(range(n_tanks + 1))
    assert list(owned_flows(None, n_tanks)) == owned
    for i in range(1, n_tanks + 1):
        flows = owned_flows(i, n_tanks)
        expected = 'mpc' if n_tanks == 1 else f'src_tank_{i}'
        assert setpoint_owner(flows.start, len(flows), n_tanks) == expected
    with pytest.raises(ValueError):
        owned_flows(n_tanks + 1, n_tanks)


def test_the_start_gate_names_every_endpoint_short_of_its_peers():
    """Peers are counted among the reporting nodes; more (a `ros2 topic echo`) is fine."""
    demand_2, demand_3 = tank_topic(2), tank_topic(3)
    reports = {  # (publishers matched per subscribed topic, subscriptions per published one)
        'src_tank_2': ({demand_3: 0}, {demand_2: 1}),
        'src_tank_3': ({demand_2: 1}, {demand_3: 2}),
    }
    assert unmatched_endpoints(reports) == [
        f'src_tank_2 subscribes to {demand_3}: 0 of 1 publishers matched']
    reports['src_tank_2'] = ({demand_3: 1}, {demand_2: 1})
    assert unmatched_endpoints(reports) == []
    reports['src_tank_1'] = ({demand_2: 0}, {})
    assert unmatched_endpoints(reports) == [  # in the order of the reports
        f'src_tank_2 publishes {demand_2}: 1 of 2 subscriptions matched',
        f'src_tank_1 subscribes to {demand_2}: 0 of 1 publishers matched']


@pytest.mark.parametrize('announced, period_s', [
    (None, HEARTBEAT_FASTEST_S),            # a beat that names no period: the fastest
    ('0.05', 0.05), ('1', 1.0), ('0.5', 0.5),
    ('nan', HEARTBEAT_FASTEST_S), ('-1', HEARTBEAT_FASTEST_S), ('fast', HEARTBEAT_FASTEST_S)])
def test_a_silent_node_is_stale_after_the_beats_its_own_period_gives(announced, period_s):
    timeout_s = HEARTBEAT_MISSES * period_s
    health = LineHealth(NODES, 3, DT_S)
    assert health.state('plant', 0.0).level == STALE, 'never heard: stale'
    assert health.lost(0.0, ['plant']) == [], 'a node not yet heard is not lost'
    values = {} if announced is None else {HEARTBEAT_PERIOD_KEY: announced}
    health.heard('plant', 10.0, WARN, 'late', values)
    assert health.state('plant', 10.0 + timeout_s - 0.01).level == WARN, \
        'its own level is passed through'
    assert health.state('plant', 10.0 + timeout_s + 0.01).level == STALE
    assert health.lost(10.0 + timeout_s + 0.01, ['plant']) == ['plant']


@pytest.mark.parametrize('speed', [1.0, 2.0, 6.0, 10.0, 30.0, 60.0])
def test_a_loss_is_seen_within_two_samples_at_any_speed_up_to_x60(speed):
    """A node beats at its paced period, naming it; its last beat arrives one period late and
    it dies just after; the watcher looks at the fastest period. The health (not a formula
    of its constants) must call it lost within 2 samples of wall time, and at x60 also
    within the 500 ms of a redundant pair."""
    sample_s = DT_S / speed
    period_s = heartbeat_period_s((DT_S, speed))
    values = {HEARTBEAT_PERIOD_KEY: f'{period_s:g}'}
    health = LineHealth(NODES, 3, DT_S)
    beats = [k * period_s for k in range(20)]
    for at in beats[:-1]:
        health.heard('src_tank_2', at, OK, 'running', values)
    died_s = beats[-1] + period_s          # the last beat, one period late; then nothing
    health.heard('src_tank_2', died_s, OK, 'running', values)
    look_s = died_s
    while not health.lost(look_s, ['src_tank_2']):
        look_s += HEARTBEAT_FASTEST_S
        assert look_s - died_s < 10 * sample_s, 'never reported lost'
    # The loss counts from the last beat that came on time (the late one was its last).
    seen_after_s = look_s - beats[-1]
    assert seen_after_s <= 2 * sample_s, \
        f'x{speed:g}: lost after {seen_after_s:.3f} s, more than 2 samples ({sample_s:g} s)'
    if speed >= 60.0:
        assert seen_after_s <= 0.5, seen_after_s
    assert health.state('src_tank_2', look_s - HEARTBEAT_FASTEST_S).level == OK


@pytest.mark.parametrize('dt_s, speed, expected_s', [
    (10.0, 60.0, 0.05), (10.0, 600.0, HEARTBEAT_FASTEST_S), (10.0, 30.0, 0.1),
    (10.0, 1.0, 1.0), (10.0, 0.0, HEARTBEAT_UNPACED_S), (None, None, HEARTBEAT_UNPACED_S)])
def test_the_heartbeat_period_follows_the_pace_within_its_bounds(dt_s, speed, expected_s):
    pace = None if dt_s is None else (dt_s, speed)
    assert heartbeat_period_s(pace) == pytest.approx(expected_s)


def test_a_controller_that_stops_answering_is_an_error_two_samples_later():
    health = LineHealth(NODES, 3, DT_S)
    for k in range(5):
        t = k * DT_S
        health.new_sample(t, Structure.MPC if k else None)
        health.heard('mpc', 0.0)
        if k < 2:
            health.answered('mpc', t)       # answers samples 0 and 1, then is lost
        level = health.state('mpc', 0.0).level
        assert level == (ERROR if k >= 4 else OK), f'sample {k}: {level}'


def test_a_controller_the_line_fell_back_from_is_not_missing_answers_it_is_not_asked_for():
    """The MPC hung (SIGSTOP) misses samples, the line falls back to src_tracking, and the
    MPC, continued, answers the sample it was stopped in, by then too old to clear a miss.
    It answers nothing more (it no longer drives): its heartbeat decides. A clean-clone run of
    the fault matrix (mpc:stop) saw it ERROR to the end and never healthy again."""
    health = LineHealth(NODES, 3, DT_S)
    health.new_sample(0.0, None)
    for k in range(1, 10):               # answers 0..2, hung from sample 3
        if k <= 3:
            health.answered('mpc', (k - 1) * DT_S)
        health.new_sample(k * DT_S, Structure.MPC if k < 6 else Structure.SRC_TRACKING)
        health.heard('mpc', 0.0)
    assert health.state('mpc', 0.0).level == OK, health.state('mpc', 0.0)
    health.answered('mpc', 3 * DT_S)     # the late answer of the sample it hung in
    health.new_sample(10 * DT_S, Structure.SRC_TRACKING)
    assert health.state('mpc', 0.0).level == OK, health.state('mpc', 0.0)
    # Asked again (the structure back to the MPC), it must answer again.
    for k in range(11, 14):
        health.new_sample(k * DT_S, Structure.MPC)
    assert health.state('mpc', 0.0).level == ERROR, health.state('mpc', 0.0)


def test_an_answer_still_in_flight_is_not_a_miss():
    health = LineHealth(NODES, 3, DT_S)
    health.heard('src_tank_2', 0.0)
    for k in range(1, 20):
        health.new_sample(k * DT_S, Structure.SRC_TRACKING)
        health.answered('src_tank_2', (k - 1) * DT_S)   # always a sample behind
        assert health.state('src_tank_2', 0.0).level == OK


@pytest.mark.parametrize('members', [('mpc',), ('mpc', 'mpc_standby')])
def test_a_controller_is_lost_by_its_beats_only_while_the_current_sample_is_unanswered(
        members):
    """Every member's beats late past their timeout (the watcher's view under load) does not
    make a controller that answers the current sample lost; once a sample goes unanswered
    with the beats still lost, it is lost at once (not two samples later)."""
    health = LineHealth(NODES + ('mpc_standby',), 3, DT_S)
    timeout_s = HEARTBEAT_MISSES * HEARTBEAT_FASTEST_S
    for name in members:
        health.heard(name, 0.0)
    health.new_sample(0.0, None)
    health.answered('mpc', 0.0)
    late_s = timeout_s + 0.01
    assert health.lost(late_s, members) == list(members), 'the beats are lost'
    assert health.controller_lost(late_s, 'mpc', members) is None, \
        'it answered the current sample: alive'
    health.new_sample(DT_S, Structure.MPC)          # sample 1 starts, not answered yet
    why = health.controller_lost(late_s, 'mpc', members)
    assert why is not None and 'not answered' in why, why
    health.answered('mpc', DT_S)
    assert health.controller_lost(late_s, 'mpc', members) is None
    # One member beating keeps the pair alive even with the sample unanswered.
    health.new_sample(2 * DT_S, Structure.MPC)
    health.heard(members[-1], late_s)
    assert health.controller_lost(late_s, 'mpc', members) is None


def test_fault_log_separates_exits_from_health_episodes():
    log = FaultLog(watched_by_health=['src_tank_2'])
    log.health('src_tank_2', ERROR, 10.0, 1.0)          # seen unwell (slow), not exited
    log.lost('src_tank_2', 20.0, 2.0)                   # then killed
    log.health('src_tank_2', ERROR, 30.0, 2.3)
    log.restarted('src_tank_2', 40.0)
    log.health('src_tank_2', OK, 50.0, 3.0)
    faults = log.as_list()
    assert [f['exited'] for f in faults] == [False, True]
    killed = faults[1]
    assert killed['lost_t_min'] == pytest.approx(20 / 60)
    assert killed['detected_t_min'] == pytest.approx(30 / 60)
    assert killed['recovered_t_min'] == pytest.approx(50 / 60)
    assert killed['detection_latency_ms'] == pytest.approx(300.0)


DISTURBANCES = DisturbancesMsg(0.0, (9000.0,) * 4, (0.0,) * 3)


def conditions(t_s):
    """The conditions of sample ``t_s`` (the stamp travels beside them)."""
    return Conditions((9000.0,) * 4, 4500.0, (4.0,) * 3, Structure.SRC_TRACKING)


@pytest.mark.parametrize('fail_flows, expected_q2', [((), 4200.0), ((0.0,) * 4, 0.0)])
def test_a_flow_without_setpoints_takes_its_fail_action_after_the_timeout(fail_flows,
                                                                          expected_q2):
    gate = StepGate(4, 'realtime', [4500.0] * 4, command_timeout_samples=3,
                    fail_flows_kg_min=fail_flows)
    steps = []
    for k in range(6):
        t = k * DT_S
        gate.sample_published(t, 0.0)
        gate.add_conditions(t, conditions(t))
        gate.add_disturbances(t, DISTURBANCES)
        gate.add_setpoints(t, 0, [4100.0, 4100.0])
        gate.add_setpoints(t, 3, [4300.0])
        if k == 0:
            gate.add_setpoints(t, 2, [4200.0])       # station 2 answers once, then is lost
        gate.tick()
        step = gate.poll(0.0)
        if step is None:
            gate.tick()
            step = gate.poll(0.0)
        steps.append(step)
    assert [s.late_flows for s in steps] == [()] + [(2,)] * 5
    assert [s.timed_out_flows for s in steps] == [()] * 4 + [(2,)] * 2
    assert [s.setpoints[2] for s in steps[:4]] == [4200.0] * 4, 'fail-last before the timeout'
    assert [s.setpoints[2] for s in steps[4:]] == [expected_q2] * 2
    assert gate.stale_samples == [0, 0, 5, 0]
