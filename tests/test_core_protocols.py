"""The pure per-sample protocols: what a station computes when, and when the plant steps.

No DDS: the protocol objects are fed messages in the orders DDS may deliver them, and their
decisions are checked against the rules in their docstrings (and, for the stations, against
the in-process line, which is built on the same objects).
"""
import math

from numpy.testing import assert_allclose
import pytest

from tank_msgs_py.codec import DemandMsg, DisturbancesMsg
from tank_msgs_py.conditions import Conditions
from tank_msgs_py.contract import Structure
from tank_msgs_py.sync import Idle
from tank_plant.model import LineParams
from tank_plant.step_gate import Step, StepGate, Timeout
from tank_src_controllers.protocol import (DEMAND_HOLD_SAMPLES, SrcLine, StationProtocol,
                                           StationReply)
from tank_src_controllers.structures import TankStation

DT_S = 10.0
N = 3
PARAMS = LineParams(n_tanks=N)
LEVELS = (4.0, 4.0, 4.0)
FLOWS = (4500.0,) * 4
#: The plant's truth for the gate: no plug, no leak (the supervisor's disturbances message).
DISTURBANCES = DisturbancesMsg(0.0, (9000.0,) * 4, (0.0,) * 3)


def conditions(t_s, structure=Structure.SRC_TRACKING, maxima=(9000.0,) * 4):
    """The conditions of sample ``t_s`` (the stamp travels beside them)."""
    return Conditions(tuple(maxima), 4500.0, (4.0,) * N, Structure(structure))


def station(tank):
    return StationProtocol(TankStation(tank, PARAMS, 'src_tracking'), N, DT_S)


def feed_line(protocol, t_s, structure=Structure.SRC_TRACKING, order=('l', 'a', 'c')):
    parts = {'l': lambda: protocol.add_levels(t_s, LEVELS),
             'a': lambda: protocol.add_applied(t_s, FLOWS),
             'c': lambda: protocol.add_conditions(t_s, conditions(t_s, structure))}
    for part in order:
        parts[part]()


def demand(t_s, inlet=9000.0, offer=4500.0):
    return DemandMsg(t_s, 4500.0, inlet, offer, 4500.0, 0.0, 4500.0)


# --- station protocol -------------------------------------------------------------------

@pytest.mark.parametrize('order', ['lac', 'cal', 'alc', 'cla'])
def test_last_station_answers_once_its_line_parts_are_in_any_order(order):
    p = station(N)
    feed_line(p, 0.0, order=order[:2])
    assert p.poll() is None, 'answered before every part of the sample was in'
    feed_line(p, 0.0, order=order[2])
    reply = p.poll()
    assert isinstance(reply, StationReply) and reply.t_s == 0.0
    assert reply.first_flow_index == N and len(reply.setpoints) == 1
    assert reply.seeded, 'the first sample seeds the law from the applied flows'
    assert p.poll() is None, 'a sample is answered once'


def test_middle_station_waits_for_the_downstream_demand_of_the_same_sample():
    p = station(2)
    feed_line(p, 0.0)
    assert p.poll() is None
    p.add_demand(3, demand(0.0))
    assert isinstance(p.poll(), StationReply)


def test_upstream_offer_of_the_previous_sample_is_waited_for_once_running():
    p = station(2)
    feed_line(p, 0.0)
    p.add_demand(3, demand(0.0))
    assert isinstance(p.poll(), StationReply)
    feed_line(p, 10.0)
    p.add_demand(3, demand(10.0))
    assert p.poll() is None, 'station 2 must use station 1\'s offer of the previous sample'
    p.add_demand(1, demand(0.0, offer=4000.0))
    reply = p.poll()
    assert isinstance(reply, StationReply) and not reply.seeded


def test_first_station_needs_no_upstream_and_owns_the_tpm():
    p = station(1)
    feed_line(p, 0.0)
    p.add_demand(2, demand(0.0))
    reply = p.poll()
    assert reply.first_flow_index == 0 and len(reply.setpoints) == 2


def test_mpc_samples_are_idle_and_the_return_reseeds():
    p = station(N)
    feed_line(p, 0.0)
    assert isinstance(p.poll(), StationReply)
    feed_line(p, 10.0, Structure.MPC)
    assert p.poll() == Idle(10.0)
    feed_line(p, 20.0)
    reply = p.poll()
    assert isinstance(reply, StationReply) and reply.seeded, \
        'back from the MPC the law starts again from the applied flows'


def test_a_restarted_station_joins_at_the_newest_sample():
    """History a late joiner receives (transient-local streams) is not worked through."""
    p = station(N)
    for t_s in (0.0, 10.0, 20.0):
        feed_line(p, t_s)
    reply = p.poll()
    assert reply.t_s == 20.0 and reply.seeded
    assert p.poll() is None


def test_in_process_line_equals_protocols_fed_like_the_nodes():
    """SrcLine is the same protocol objects; check its wiring against a hand-fed copy."""
    line = SrcLine(PARAMS, DT_S, 'src_bias')
    by_hand = [StationProtocol(TankStation(i, PARAMS, 'src_bias'), N, DT_S)
               for i in range(1, N + 1)]
    maxima = (9000.0, 9000.0, 9000.0, 3500.0)
    levels, flows = list(LEVELS), list(FLOWS)
    for k in range(30):
        t_s = k * DT_S
        c = conditions(t_s, Structure.SRC_BIAS, maxima)
        expected = [0.0] * (N + 1)
        for p in by_hand:
            p.add_levels(t_s, levels)
            p.add_applied(t_s, flows)
            p.add_conditions(t_s, c)
        for i in range(N, 0, -1):
            reply = by_hand[i - 1].poll()
            for j in (i - 1, i + 1):
                if 1 <= j <= N:
                    by_hand[j - 1].add_demand(i, reply.demand)
            expected[reply.first_flow_index:reply.first_flow_index + len(reply.setpoints)] = \
                reply.setpoints
        got = line.step(t_s, levels, c, flows)
        assert_allclose(got, expected, rtol=0, atol=0, err_msg=f'sample {k}')
        flows = [min(q, m) for q, m in zip(got, maxima)]
        levels = [h + (flows[i] - flows[i + 1]) * DT_S / 60.0 / 50265.48
                  for i, h in enumerate(levels)]


# --- plant step gate --------------------------------------------------------------------

def gate(mode, timeout_s=2.0):
    g = StepGate(N + 1, mode, FLOWS, timeout_s)
    g.sample_published(0.0, now_s=100.0)
    return g


def test_lockstep_steps_when_conditions_and_every_flow_are_in():
    g = gate('lockstep')
    g.add_setpoints(0.0, 3, [4400.0])
    g.add_setpoints(0.0, 2, [4300.0])
    assert g.poll(100.1) is None
    g.add_conditions(0.0, conditions(0.0))
    g.add_disturbances(0.0, DISTURBANCES)
    assert g.poll(100.1) is None, 'q0 and q1 (station 1) are missing'
    g.add_setpoints(0.0, 0, [4100.0, 4200.0])
    step = g.poll(100.1)
    assert isinstance(step, Step)
    assert step.setpoints == (4100.0, 4200.0, 4300.0, 4400.0) and step.late_flows == ()
    assert g.poll(100.2) is None, 'one step per published sample'


def test_lockstep_timeout_names_who_is_missing():
    g = gate('lockstep', timeout_s=2.0)
    g.add_conditions(0.0, conditions(0.0))
    g.add_disturbances(0.0, DISTURBANCES)
    g.add_setpoints(0.0, 3, [4500.0])
    assert g.poll(101.9) is None
    decision = g.poll(102.1)
    assert isinstance(decision, Timeout)
    assert 'src_node of tank 1, src_node of tank 2 (flow setpoints q0, q1, q2)' \
        in decision.message


def test_lockstep_timeout_names_the_mpc_and_the_supervisor():
    g = gate('lockstep')
    assert 'supervisor_node (conditions, disturbances)' in g.poll(103.0).message
    g = gate('lockstep')
    g.add_conditions(0.0, conditions(0.0, Structure.MPC))
    g.add_disturbances(0.0, DISTURBANCES)
    assert 'mpc_node (flow setpoints q0, q1, q2, q3)' in g.poll(103.0).message


def test_answers_to_past_samples_are_dropped():
    g = gate('lockstep')
    g.add_conditions(0.0, conditions(0.0))
    g.add_disturbances(0.0, DISTURBANCES)
    g.add_setpoints(0.0, 0, [4000.0] * 4)
    assert isinstance(g.poll(100.0), Step)
    g.sample_published(10.0, now_s=100.5)
    g.add_setpoints(0.0, 0, [1.0] * 4)
    g.add_conditions(10.0, conditions(10.0))
    g.add_disturbances(10.0, DISTURBANCES)
    assert g.poll(100.6) is None, 'a setpoint stamped t = 0 must not answer t = 10 s'


def test_realtime_waits_for_the_tick_then_steps_with_complete_answers():
    g = gate('realtime')
    g.add_conditions(0.0, conditions(0.0))
    g.add_disturbances(0.0, DISTURBANCES)
    g.add_setpoints(0.0, 0, [4000.0] * 4)
    assert g.poll(100.0) is None, 'real time steps on the wall clock, not on answers'
    g.tick()
    assert isinstance(g.poll(100.0), Step)


def test_realtime_steps_with_the_last_setpoints_one_tick_late():
    g = gate('realtime')
    g.add_conditions(0.0, conditions(0.0))
    g.add_disturbances(0.0, DISTURBANCES)
    g.add_setpoints(0.0, 1, [4100.0, 4200.0, 4300.0])
    g.tick()
    assert g.poll(100.0) is None, 'a late answer is waited for until the next tick'
    g.tick()
    step = g.poll(100.0)
    assert step.late_flows == (0,) and step.setpoints == (4500.0, 4100.0, 4200.0, 4300.0)
    # The forcing tick is also the next sample's tick: it steps as soon as it is answered.
    g.sample_published(10.0, now_s=100.0)
    g.add_conditions(10.0, conditions(10.0))
    g.add_disturbances(10.0, DISTURBANCES)
    g.add_setpoints(10.0, 0, [4000.0] * 4)
    assert isinstance(g.poll(100.0), Step)


def test_realtime_without_any_conditions_steps_with_none():
    g = gate('realtime')
    g.tick()
    g.tick()
    step = g.poll(100.0)
    assert step.conditions is None and step.late_flows == (0, 1, 2, 3)
    assert all(math.isclose(q, 4500.0) for q in step.setpoints)


# --- real time: substitutes for lost neighbours and a lost supervisor (rule 4) ----------

def timed_station(tank, timeout_s=0.05):
    return StationProtocol(TankStation(tank, PARAMS, 'src_tracking'), N, DT_S, timeout_s)


def test_missing_downstream_demand_is_substituted_after_the_deadline():
    p = timed_station(2)
    feed_line(p, 0.0)
    assert p.poll(now_s=100.0) is None
    assert p.poll(now_s=100.049) is None, 'substituted before the deadline'
    reply = p.poll(now_s=100.06)
    assert reply.substituted == ('downstream',)
    assert reply.demand.outlet_demand == pytest.approx(reply.setpoints[0]), \
        'no downstream claim: the outlet is limited by its own demand and maximum only'


@pytest.mark.parametrize('age_samples, held', [
    (1, True), (DEMAND_HOLD_SAMPLES, True), (DEMAND_HOLD_SAMPLES + 1, False)])
def test_a_late_downstream_demand_is_replaced_by_its_newest_while_recent(age_samples, held):
    """Its newest demand stands in for a late one while the plant would hold its valves."""
    p = timed_station(2)
    t_s = age_samples * DT_S
    p.add_demand(3, demand(0.0, inlet=3000.0))      # station 3 claimed 3000 at t = 0
    feed_line(p, t_s)
    assert p.poll(now_s=100.0) is None, 'waits for the demand of the sample until the deadline'
    reply = p.poll(now_s=100.06)
    assert reply.t_s == t_s and reply.substituted == ('downstream',)
    if held:
        assert reply.setpoints[0] <= 3000.0 + 1e-9, \
            f'{age_samples} samples old: the claim of 3000 must still bound the outlet'
    else:
        assert reply.setpoints[0] > 3000.0, \
            f'{age_samples} samples old: too old to hold, no claim'


def test_missing_upstream_offer_is_the_applied_inlet_flow():
    p = timed_station(3)
    feed_line(p, 0.0)
    assert isinstance(p.poll(now_s=0.0), StationReply)
    feed_line(p, 10.0)
    assert p.poll(now_s=1.0) is None, 'waits for station 2\'s offer of the previous sample'
    reply = p.poll(now_s=1.06)
    assert reply.substituted == ('upstream',) and not reply.seeded


def test_lost_supervisor_conditions_in_force_are_used_after_the_deadline():
    p = timed_station(N)
    feed_line(p, 0.0)
    assert isinstance(p.poll(now_s=0.0), StationReply)
    p.add_levels(10.0, LEVELS)
    p.add_applied(10.0, FLOWS)
    assert p.poll(now_s=1.0) is None
    reply = p.poll(now_s=1.06)
    assert reply.t_s == 10.0 and 'conditions' in reply.substituted


def test_lockstep_never_substitutes():
    p = station(2)
    feed_line(p, 0.0)
    assert p.poll(now_s=0.0) is None
    assert p.poll(now_s=1e9) is None, 'lockstep (no timeout) must wait'
