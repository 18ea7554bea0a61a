"""Hot standby: the pure arbitration of a redundant pair (tank_msgs_py.redundancy), the
plant's count of setpoints from two publishers (StepGate), its setpoint receipts (codec)
and the health's drivers."""
import random
import re

import pytest

from tank_msgs_py import codec
from tank_msgs_py.contract import OK, RECEIPT_FIELDS, Structure
from tank_msgs_py.redundancy import (Arbiter, member_name, primary_of, PRIMARY, PUBLISH,
                                     REJOIN_GRACE_S, role_in_args, SILENT, STANDBY, WAIT)
from tank_plant.model import LineParams
from tank_plant.step_gate import LOCKSTEP, REALTIME, StepGate
from tank_supervisor.health import LineHealth

DT_S = 10.0
#: Wall seconds: a sample every 1/6 s (x60), takeover after 40 % of it.
PERIOD_S = DT_S / 60.0
TAKEOVER_S = 0.4 * PERIOD_S


def pair(**kwargs):
    primary = Arbiter('src_tank_2', PRIMARY, DT_S, TAKEOVER_S, **kwargs)
    standby = Arbiter('src_tank_2_standby', STANDBY, DT_S, TAKEOVER_S)
    return primary, standby


def test_names_of_a_pair():
    assert member_name('src_tank_2', STANDBY) == 'src_tank_2_standby'
    assert member_name('mpc', PRIMARY) == 'mpc'
    assert primary_of('mpc_standby') == 'mpc' and primary_of('src_tank_3') == 'src_tank_3'
    assert role_in_args(['--ros-args', '-p', 'tank:=2', '-p', 'role:=standby']) == STANDBY
    assert role_in_args(['--ros-args', '-p', 'tank:=2']) == PRIMARY
    with pytest.raises(ValueError, match='role must be one of'):
        Arbiter('x', 'spare', DT_S, TAKEOVER_S)
    with pytest.raises(ValueError, match='fence_s'):
        Arbiter('x', PRIMARY, DT_S, TAKEOVER_S, fence_s=TAKEOVER_S)


def test_primary_drives_and_standby_stays_silent_while_the_primary_answers():
    primary, standby = pair()
    for k in range(5):
        t, ref = k * DT_S, 100.0 + k * PERIOD_S
        assert primary.reply(t, ref, ref + 0.002) == PUBLISH
        # Whichever comes first at the standby, its own reply or the primary's answer.
        if k % 2:
            standby.partner_answered(t)
            assert standby.reply(t, ref, ref + 0.003) == SILENT
        else:
            assert standby.reply(t, ref, ref + 0.001) == WAIT
            standby.partner_answered(t)
        assert standby.due(ref + 10 * TAKEOVER_S) is None
    assert primary.driving and not standby.driving


def test_standby_takes_over_when_the_primary_answer_is_missing_after_takeover_s():
    primary, standby = pair()
    standby.partner_answered(0.0)
    assert standby.reply(0.0, 100.0, 100.001) == SILENT
    # Sample 1: the primary is dead; the standby's reply is ready at once.
    assert standby.reply(DT_S, 100.2, 100.201) == WAIT
    assert standby.due(100.2 + TAKEOVER_S - 1e-3) is None
    assert standby.due(100.2 + TAKEOVER_S) == DT_S
    standby.take_over(DT_S)
    assert standby.driving
    # From then on it publishes every sample, on time.
    assert standby.reply(2 * DT_S, 100.4, 100.402) == PUBLISH


def test_a_returning_primary_comes_back_as_standby_and_drives_only_if_the_standby_is_gone():
    primary = Arbiter('src_tank_2', PRIMARY, DT_S, TAKEOVER_S, partner_known=True)
    assert not primary.driving
    primary.partner_answered(0.0)
    assert primary.reply(0.0, 10.0, 10.001) == SILENT
    assert primary.reply(DT_S, 10.2, 10.201) == WAIT
    primary.partner_answered(DT_S)
    assert primary.due(10.2 + TAKEOVER_S) is None and not primary.driving
    # The standby is lost at sample 2: the returning primary takes the valves in its window.
    assert primary.reply(2 * DT_S, 10.4, 10.401) == WAIT
    assert primary.due(10.4 + TAKEOVER_S) == 2 * DT_S


def test_a_hand_back_command_moves_the_drive_without_two_drivers():
    primary, standby = pair(partner_known=True)
    standby.take_over(0.0)
    assert standby.reply(DT_S, 1.0, 1.001) == PUBLISH and primary.reply(DT_S, 1.0, 1.001) == WAIT
    primary.partner_answered(DT_S)
    for member in (primary, standby):
        member.command('src_tank_2')
        member.command('src_tank_9')   # another pair's command changes nothing
    assert not standby.driving
    # Sample 2: both stand by; only the commanded primary takes over, after takeover_s.
    assert standby.reply(2 * DT_S, 1.2, 1.201) == WAIT
    assert primary.reply(2 * DT_S, 1.2, 1.201) == WAIT
    assert standby.due(1.2 + TAKEOVER_S) is None
    assert primary.due(1.2 + TAKEOVER_S) == 2 * DT_S
    primary.take_over(2 * DT_S)
    standby.partner_answered(2 * DT_S)
    assert standby.due(1.2 + 1.2 * TAKEOVER_S) is None
    assert primary.reply(3 * DT_S, 1.4, 1.401) == PUBLISH


def test_a_late_or_gapped_driver_fences_itself_when_it_has_a_partner():
    late, _ = pair(partner_known=True)
    late.driving = True
    assert late.reply(0.0, 5.0, 5.001) == PUBLISH
    # The reply comes after the fence age: the standby may already have taken this sample.
    assert late.reply(DT_S, 5.2, 5.2 + late.fence_s + 1e-3) == WAIT and not late.driving
    # ... so it does not take that sample over either: only the partner's window is open.
    assert late.due(5.2 + TAKEOVER_S) is None
    assert late.reply(2 * DT_S, 5.4, 5.401) == WAIT
    assert late.due(5.4 + TAKEOVER_S) == 2 * DT_S, 'the next sample is open again'
    gapped, _ = pair(partner_known=True)
    gapped.driving = True
    assert gapped.reply(0.0, 5.0, 5.001) == PUBLISH
    # Cut off for samples 1..9 (a partition): its next reply is sample 10, inputs fresh.
    assert gapped.reply(10 * DT_S, 7.0, 7.001) == SILENT and not gapped.driving
    # Without a partner nothing fences: the behaviour of a line without standbys.
    alone = Arbiter('src_tank_2', PRIMARY, DT_S, TAKEOVER_S)
    assert alone.reply(0.0, 5.0, 5.001) == PUBLISH
    assert alone.reply(10 * DT_S, 7.0, 9.0) == PUBLISH


def test_both_driving_resolves_to_the_standby_unless_the_primary_was_commanded():
    primary, standby = pair(partner_known=True)
    primary.driving = standby.driving = True
    for member in (primary, standby):
        member.reply(0.0, 1.0, 1.001)
    primary.partner_answered(0.0)
    standby.partner_answered(0.0)
    assert standby.driving and not primary.driving
    primary, standby = pair(partner_known=True)
    for member in (primary, standby):
        member.command('src_tank_2')
        member.driving = True
        member.reply(0.0, 1.0, 1.001)
        member.partner_answered(0.0)
    assert primary.driving and not standby.driving


def test_a_starved_member_leaves_the_sample_when_its_takeover_window_closed():
    """Its partner's window may be open by then: the plant holds the setpoint instead."""
    _, standby = pair()
    assert standby.reply(0.0, 1.0, 1.001) == WAIT
    assert standby.due(1.0 + 1.6 * TAKEOVER_S) is None
    assert standby.due(1.0 + 1.2 * TAKEOVER_S) is None, 'a closed window stays closed'
    # The partner answered sample 0 after all: sample 1 is an ordinary one again.
    standby.partner_answered(0.0)
    assert standby.reply(DT_S, 1.2, 1.201) == WAIT
    assert standby.due(1.2 + 1.2 * TAKEOVER_S) == DT_S


def test_lockstep_standby_never_takes_over_on_time():
    standby = Arbiter('mpc_standby', STANDBY, DT_S, 0.0)
    assert standby.reply(0.0, 1.0, 100.0) == SILENT
    assert standby.due(1e9) is None


def simulate_pair(seed, samples=200, kill_at=None, cut=None, sever=None):
    """A primary and a standby exchanging answers over a link with random latencies.

    Each sample's inputs reach both members at the reference time; each member's reply is
    ready after a random processing delay below fence_s; a published answer reaches the
    partner after a random link delay below takeover_s - fence_s, directly and through the
    plant's receipt (two hops, each below half that). ``kill_at``: the primary is dead from
    that sample on; ``cut``: (first, last) samples the primary receives nothing and reaches
    nobody (a partition); ``sever``: (first, last) samples the direct link between the
    members is down (both reach the plant). Events run in time order. Returns, per sample,
    who published it.
    """
    rng = random.Random(seed)
    primary, standby = pair()
    members = {'p': primary, 's': standby}
    for m in members.values():
        m.partner_seen()
    published = []
    for k in range(samples):
        t, ref = k * DT_S, 100.0 + k * PERIOD_S
        cut_off = cut is not None and cut[0] <= k <= cut[1]
        reachable = {'p': (kill_at is None or k < kill_at) and not cut_off, 's': True}
        events = [(ref + rng.uniform(0.0, 0.9) * primary.fence_s, 0, 'ready', m)
                  for m in members if reachable[m]]
        events.sort()
        who = []
        while events:
            at, _order, kind, m = events.pop(0)
            member, other = members[m], 'p' if m == 's' else 's'
            published_now = False
            if kind == 'ready':
                decision = member.reply(t, ref, at)
                published_now = decision == PUBLISH
                if decision == WAIT:
                    events.append((ref + TAKEOVER_S, 2, 'deadline', m))
            elif kind == 'deliver':
                member.partner_answered(t)
            elif kind == 'deadline' and member.due(at) is not None:
                member.take_over(t)
                published_now = True
            if published_now:
                who.append(m)
                severed = sever is not None and sever[0] <= k <= sever[1]
                if reachable[other]:
                    budget = TAKEOVER_S - primary.fence_s
                    if not severed:
                        events.append((at + rng.uniform(0.0, 0.9) * budget, 1, 'deliver',
                                       other))
                    receipt = rng.uniform(0.0, 0.45) * budget + rng.uniform(0.0, 0.45) * budget
                    events.append((at + receipt, 1, 'deliver', other))
            events.sort()
        published.append(who)
    return published


@pytest.mark.parametrize('seed', range(20))
def test_a_simulated_pair_has_one_driver_per_sample_through_a_kill_and_a_partition(seed):
    published = simulate_pair(seed, kill_at=50)
    assert all(len(who) == 1 for who in published), published
    assert all(who == ['p'] for who in published[:50])
    # The standby takes the first sample the primary does not answer.
    assert all(who == ['s'] for who in published[50:])

    published = simulate_pair(seed, cut=(60, 69))
    assert all(len(who) == 1 for who in published), published
    assert all(who == ['s'] for who in published[60:70]), published[60:70]
    # After the heal the primary comes back silent: the standby keeps the valves.
    assert all(who == ['s'] for who in published[70:]), published[70:]


@pytest.mark.parametrize('seed', range(20))
def test_a_pair_whose_direct_link_is_down_keeps_its_driver_through_the_plant_receipts(seed):
    # The primary's answers reach the standby only as the plant's receipts: the standby
    # never takes over, for one sample (a cut's edge: the answer reached the plant, not the
    # partner) or for many.
    for sever in ((60, 60), (60, 69)):
        published = simulate_pair(seed, sever=sever)
        assert all(who == ['p'] for who in published), (sever, published)


def test_plant_counts_samples_whose_setpoints_came_from_two_publishers():
    gate = StepGate(3, LOCKSTEP, [4500.0] * 3)
    gate.sample_published(0.0, 0.0)
    gate.add_conditions(0.0, object())
    gate.add_disturbances(0.0, object())
    gate.add_setpoints(0.0, 0, [4000.0, 4100.0], 'src_tank_1')
    gate.add_setpoints(0.0, 2, [4200.0], 'src_tank_2')
    gate.add_setpoints(0.0, 2, [4200.0], 'src_tank_2')   # the same publisher again: one driver
    assert gate.poll(0.0) is not None
    assert gate.conflicting_samples == [0, 0, 0]
    gate.sample_published(10.0, 1.0)
    gate.add_conditions(10.0, object())
    gate.add_disturbances(10.0, object())
    gate.add_setpoints(10.0, 0, [4000.0, 4100.0], 'src_tank_1')
    gate.add_setpoints(10.0, 2, [4200.0], 'src_tank_2')
    gate.add_setpoints(10.0, 2, [4300.0], 'src_tank_2_standby')
    # An answer to a past sample is dropped, so it conflicts with nothing.
    gate.add_setpoints(0.0, 2, [4400.0], 'src_tank_2_standby')
    step = gate.poll(1.0)
    assert step.setpoints[2] == 4300.0
    assert gate.conflicting_samples == [0, 0, 1]
    # The step names the flow and its publishers (the plant logs the split brain).
    assert step.conflicts == ((2, ('src_tank_2', 'src_tank_2_standby')),), step.conflicts


def test_setpoints_are_taken_only_for_a_sample_not_yet_integrated():
    # Whether they were taken is what the plant's receipt reports.
    gate = StepGate(3, REALTIME, [4500.0] * 3)
    gate.sample_published(0.0, 0.0)
    assert gate.add_setpoints(0.0, 0, [4000.0, 4100.0, 4200.0], 'src_tank_1')
    gate.add_conditions(0.0, object())
    gate.add_disturbances(0.0, object())
    gate.tick()
    assert gate.poll(0.0) is not None
    # Stepped, the next sample not yet published (or the run at its end): sample 0 is past.
    assert not gate.add_setpoints(0.0, 2, [4200.0], 'src_tank_2_standby')
    gate.sample_published(10.0, 1.0)
    assert not gate.add_setpoints(0.0, 2, [4200.0], 'src_tank_2_standby')
    assert gate.add_setpoints(10.0, 2, [4200.0], 'src_tank_2')
    gate.tick()
    gate.tick()
    step = gate.poll(1.0)
    assert step.conflicts == () and gate.conflicting_samples == [0, 0, 0]


def test_a_restarted_plant_takes_no_answer_to_a_sample_before_the_one_it_resumes_at():
    # Its subscriptions get every writer's latched backlog before it publishes again.
    gate = StepGate(3, REALTIME, [4500.0] * 3)
    gate.resume_at(30.0)
    assert not gate.add_setpoints(20.0, 0, [4000.0, 4100.0, 4200.0], 'src_tank_1')
    assert gate.add_setpoints(30.0, 0, [4000.0, 4100.0, 4200.0], 'src_tank_1')


RECEIPT_LIMITS = codec.LineLimits.of(LineParams(n_tanks=3))


def test_a_receipt_names_its_sample_flows_and_the_setpoints_publisher():
    values = codec.pack_receipt(20.0, 2, 2)
    assert len(values) == len(RECEIPT_FIELDS)
    assert codec.unpack_receipt(values, RECEIPT_LIMITS) == (20.0, 2, 2)
    labels = [','.join(RECEIPT_FIELDS), codec.received_from_label('src_tank_2_standby')]
    assert codec.received_from(labels) == 'src_tank_2_standby'
    assert codec.publisher_of(labels) == '', 'the receipt is the plant\'s, not the station\'s'


@pytest.mark.parametrize('data, words', [
    ([0.0, 0.0], 'expected [t_s, first_flow_index, n_flows], got 2 values'),
    ([float('nan'), 0.0, 1.0], 'not a finite number'),
    ([-10.0, 0.0, 1.0], 'negative sample stamp'),
    ([0.0, 4.0, 1.0], 'first flow index 4 outside 0..3'),
    ([0.0, 2.0, 3.0], 'number of flows 3 outside 1..2'),
    ([0.0, 0.0, 0.0], 'number of flows 0 outside 1..4'),
])
def test_a_bad_receipt_is_refused_for_its_reason(data, words):
    with pytest.raises(codec.InvalidMessage, match=re.escape(words)):
        codec.unpack_receipt(data, RECEIPT_LIMITS)


def test_health_lists_roles_and_who_drives():
    names = ['plant', 'src_tank_1', 'src_tank_1_standby']
    health = LineHealth(names, 1, DT_S)
    health.heard('plant', 0.0, OK, 'running', {'t_s': '0'})
    health.heard('src_tank_1', 0.0, OK, 'ok', {'role': 'primary', 'driving': 'False'})
    health.heard('src_tank_1_standby', 0.0, OK, 'ok', {'role': 'standby', 'driving': 'True'})
    health.new_sample(0.0, Structure.SRC_TRACKING)
    # The slot's answer counts for the pair, whichever member published it.
    health.answered('src_tank_1', 0.0)
    states = health.states(0.1)
    assert states['src_tank_1'].role == 'primary' and not states['src_tank_1'].driving
    assert states['src_tank_1_standby'].driving
    assert states['plant'].role is None
    assert health.drivers(0.1) == {'src_tank_1': ['src_tank_1_standby']}
    # A member not heard any more drives nothing.
    assert health.drivers(10.0) == {'src_tank_1': []}


def test_a_member_takes_over_nothing_before_its_discovery_grace():
    """A restarted member may not have matched its partner's answers yet."""
    restarted = Arbiter('src_tank_2', PRIMARY, DT_S, TAKEOVER_S, partner_known=True,
                        started_s=50.0, grace_s=3.0)
    assert restarted.reply(0.0, 51.0, 51.001) == WAIT
    assert restarted.due(51.0 + 10 * TAKEOVER_S) is None
    assert restarted.reply(DT_S, 53.5, 53.501) == WAIT
    assert restarted.due(53.5 + 1.2 * TAKEOVER_S) == DT_S
    commanded = Arbiter('src_tank_2', PRIMARY, DT_S, TAKEOVER_S, partner_known=True,
                        started_s=50.0, grace_s=3.0)
    commanded.command('src_tank_2')
    assert commanded.reply(0.0, 51.0, 51.001) == WAIT
    assert commanded.due(51.0 + TAKEOVER_S) == 0.0


def test_a_partner_silent_for_a_sample_loses_the_valves_whatever_the_windows():
    """Liveness: both members too slow for their windows (a cold MPC solve)."""
    _, standby = pair()
    late = 2 * TAKEOVER_S    # every reply comes after the standby's window closed
    assert standby.reply(0.0, 0.0, late) == WAIT
    assert standby.due(late) is None
    assert standby.reply(DT_S, 1.0, 1.0 + late) == WAIT
    assert standby.due(1.0 + late) == DT_S, 'due at once, whatever the window'
    standby.take_over(DT_S)
    assert standby.driving
    # The primary role waits one sample more; a partner's answer resets the count.
    primary = Arbiter('mpc', PRIMARY, DT_S, TAKEOVER_S, partner_known=True)
    for k in range(2):
        assert primary.reply(k * DT_S, k, k + late) == WAIT
    primary.partner_answered(DT_S)
    assert primary.reply(2 * DT_S, 2.0, 2.0 + late) == WAIT
    assert primary.reply(3 * DT_S, 3.0, 3.0 + late) == WAIT
    assert primary.reply(4 * DT_S, 4.0, 4.0 + late) == WAIT
    assert primary.due(4.0 + late) == 4 * DT_S
    # A partner's answer that was queued behind the sample's inputs still counts.
    primary.partner_answered(3 * DT_S)
    assert primary.due(4.0 + late) is None


def test_two_members_standing_by_never_take_the_same_sample_by_liveness():
    """The standby drove and answered late at sample 1: both stand by for it."""
    primary, standby = pair(partner_known=True)
    standby.partner_seen()
    standby.take_over(0.0)
    assert standby.reply(0.0, 0.0, 0.001) == PUBLISH
    primary.partner_answered(0.0)
    assert primary.reply(0.0, 0.0, 0.001) == SILENT
    late = 2 * TAKEOVER_S
    assert standby.reply(DT_S, 1.0, 1.0 + late) == WAIT and not standby.driving
    assert primary.reply(DT_S, 1.0, 1.001) == WAIT
    assert primary.due(1.0 + 1.6 * TAKEOVER_S) is None, 'its window was missed (starved)'
    # Sample 2, both late again: only the member that wins a tie takes it.
    for m in (primary, standby):
        assert m.reply(2 * DT_S, 2.0, 2.0 + late) == WAIT
    due = {m.name: m.due(2.0 + late) for m in (primary, standby)}
    assert due == {'src_tank_2': None, 'src_tank_2_standby': 2 * DT_S}, due


def test_back_from_a_gap_a_member_follows_a_sample_before_a_takeover_on_time():
    """After a partition heals, the partner's answers may be queued behind the backlog."""
    primary, _ = pair(partner_known=True)
    primary.partner_answered(0.0)
    assert primary.reply(0.0, 1.0, 1.001) == SILENT
    # Samples 1..9 never came (cut off); sample 10 comes fresh: no takeover on time yet.
    assert primary.reply(10 * DT_S, 3.0, 3.001) == SILENT
    assert primary.due(3.0 + 1.2 * TAKEOVER_S) is None
    assert primary.reply(11 * DT_S, 3.2, 3.201) == WAIT
    assert primary.reply(12 * DT_S, 3.4, 3.401) == WAIT
    # The partner's answers come late behind the backlog: neither rule 2 nor rule 5 acts.
    assert primary.due(3.4 + 1.2 * TAKEOVER_S) is None
    t = 3.001 + REJOIN_GRACE_S
    assert primary.reply(13 * DT_S, t, t + 0.001) == WAIT
    assert primary.due(t + 0.001) == 13 * DT_S
