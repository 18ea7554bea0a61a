"""The PLC's pure rules: its process (clock, writes, watchdog, state), the users file, the
tag map and the plant node's I/O rules (issue 18; docs/plant_io.md). No asyncua, no rclpy.

Truth here is physics: a tank's level changes by (q_in - q_out) t / (rho A) under constant
flows, whatever the scan period the PLC integrates it with.
"""
import math

import numpy as np
from numpy.testing import assert_allclose
import pytest

from tank_msgs_py import contract
from tank_plant import plc_users
from tank_plant.model import LineParams
from tank_plant.plc_io import (ACTIVE, Backoff, CONNECTING, CredentialsError, FeedAction,
                               LinkWatch, LOST, plc_credentials, PlcFeed, PlcRead, PlcSampler,
                               quality_of, ReturnHold, STALE_SAMPLES)
from tank_plant.plc_process import (ACCEPTED, OUT_OF_RANGE, PlcProcess, RUN, SAFE,
                                    UNKNOWN_FLOW, WRONG_TYPE)
from tank_plant.scenario import load_scenario, parse_scenario
from tank_plant.tag_map import load_tag_map, parse_tag_map, TagMapError

P = LineParams()
RHO_A = P.rho_kg_m3 * P.areas_m2[0]     # kg per metre of level in one tank


def dh_m(q_in, q_out, minutes):
    """The level change of a tank under constant flows [kg/min] for ``minutes``."""
    return (q_in - q_out) * minutes / RHO_A


# --- the process --------------------------------------------------------------------------

def test_levels_follow_the_mass_balance_on_the_plc_clock():
    plc = PlcProcess(P, speed=60.0, start_wall_s=0.0)
    flows = [4500.0, 4000.0, 4500.0, 4500.0]
    assert all(r.accepted for r in plc.write_setpoints(dict(enumerate(flows)), 0.0).values())
    plc.advance_to(1.0)                     # one wall second at x60: one simulated minute
    snap = plc.snapshot()
    assert_allclose(snap.sim_time_s, 60.0, err_msg='SimTime = speed x wall time')
    assert_allclose(snap.true_levels_m, [4.0 + dh_m(4500, 4000, 1), 4.0 + dh_m(4000, 4500, 1),
                                         4.0], atol=1e-12, err_msg='mass balance')
    assert_allclose(snap.delivered_kg_min, flows, err_msg='delivered = set (no maximum hit)')
    assert snap.quality == ['good'] * 3 and snap.levels_m == snap.true_levels_m


@pytest.mark.parametrize('scans', [1, 7, 600])
def test_a_plug_acts_at_its_scenario_time_whatever_the_scan(scans):
    scenario = load_scenario('q3_plug', P)       # q3's maximum 3500 kg/min at 10 min
    plc = PlcProcess(P, scenario, speed=60.0)
    for wall_s in np.linspace(0.0, 20.0, scans + 1)[1:]:
        plc.advance_to(float(wall_s))
    snap = plc.snapshot()
    # q3 passes 4500 for 10 min, then 3500 (the plug) for 10 min; the inflow stays 4500.
    assert_allclose(snap.true_levels_m[2], 4.0 + dh_m(4500, 3500, 10), atol=1e-9,
                    err_msg=f'h3 after the plug, {scans} scans')
    assert_allclose(snap.true_levels_m[:2], [4.0, 4.0], atol=1e-12)
    if scans == 1:
        assert_allclose(snap.delivered_kg_min[3], 4000.0, err_msg='mean over the interval')
    else:
        assert_allclose(snap.delivered_kg_min[3], 3500.0, err_msg='the plugged valve passes '
                        'its maximum')


def test_watchdog_trips_at_its_time_and_the_safe_state_holds_the_levels():
    plc = PlcProcess(P, speed=60.0, watchdog_s=3.0)
    plc.advance_to(2.0)
    assert plc.mode == RUN, 'a fresh PLC runs before its first write (watchdog not armed)'
    plc.write_setpoints({0: 5000.0}, 2.0)
    h_trip = 4.0 + dh_m(5000, 4500, 3.0)        # 3 wall s at x60: 3 simulated minutes
    plc.advance_to(30.0)
    snap = plc.snapshot()
    assert snap.mode == SAFE
    assert snap.setpoints_kg_min == [0.0] * P.n_flows, 'safe state: every valve closed'
    assert_allclose(snap.true_levels_m, [h_trip, 4.0, 4.0], atol=1e-12,
                    err_msg='the old setpoints act up to the trip, then nothing moves')
    results = plc.write_setpoints({1: 4500.0}, 31.0)
    assert results[1].accepted and plc.mode == RUN, 'an accepted write leaves the safe state'
    assert plc.setpoints_kg_min == [0.0, 4500.0, 0.0, 0.0], 'unwritten flows keep safe values'


def test_configured_safe_flows():
    plc = PlcProcess(P, watchdog_s=1.0, safe_flows_kg_min=[3000.0] * 4)
    plc.write_setpoints({0: 4500.0}, 0.0)
    plc.advance_to(5.0)
    assert plc.mode == SAFE and plc.setpoints_kg_min == [3000.0] * 4
    with pytest.raises(ValueError, match='4 flows'):
        PlcProcess(P, safe_flows_kg_min=[0.0])


@pytest.mark.parametrize('index, value, why', [
    (0, math.nan, 'NaN'), (0, math.inf, 'inf'), (0, -1.0, 'outside'), (0, 9000.5, 'outside'),
    (4, 4500.0, 'unknown flow'), (-1, 4500.0, 'unknown flow'), (0, 'x', 'not a number'),
    (True, 4500.0, 'unknown flow'), (0, None, 'not a number')])
def test_bad_writes_are_refused_and_change_nothing(index, value, why):
    plc = PlcProcess(P, watchdog_s=1.0)
    before = list(plc.setpoints_kg_min)
    result = plc.write_setpoints({index: value}, 0.5)[index]
    assert not result.accepted and why in result.reason
    assert plc.setpoints_kg_min == before
    plc.advance_to(10.0)
    assert plc.mode == RUN, 'a refused write does not arm the watchdog'


@pytest.mark.parametrize('index, value, kind', [
    (0, 'x', WRONG_TYPE), (0, True, WRONG_TYPE), (0, None, WRONG_TYPE),
    (0, math.nan, OUT_OF_RANGE), (0, math.inf, OUT_OF_RANGE), (0, -1.0, OUT_OF_RANGE),
    (4, 4500.0, UNKNOWN_FLOW), (0, 4500.0, ACCEPTED)])
def test_a_write_result_names_its_kind(index, value, kind):
    """The OPC UA shell maps the kind to a status code (a wrong type: BadTypeMismatch)."""
    result = PlcProcess(P).check(index, value)
    assert result.kind == kind and result.accepted == (kind == ACCEPTED)


def test_a_write_of_items_checks_each_in_order_and_only_an_accepted_one_advances():
    plc = PlcProcess(P, speed=60.0)
    results = plc.write_items([(0, 'x'), (1, -5.0)], 1.0)
    assert [r.kind for r in results] == [WRONG_TYPE, OUT_OF_RANGE]
    assert plc.sim_time_s == 0.0 and plc.mode == RUN, 'refused only: nothing changes'
    results = plc.write_items([(0, 4400.0), (0, 4300.0), (0, 'x')], 1.0)
    assert [r.accepted for r in results] == [True, True, False]
    assert plc.setpoints_kg_min[0] == 4300.0, 'of two for one flow, the later'
    assert_allclose(plc.sim_time_s, 60.0, err_msg='advanced to the write first')


def test_wait_for_client_holds_the_clock_until_the_first_write():
    plc = PlcProcess(P, speed=60.0, wait_for_client=True)
    plc.advance_to(5.0)
    assert plc.sim_time_s == 0.0
    plc.write_setpoints({0: 4500.0}, 5.0)
    plc.advance_to(6.0)
    assert_allclose(plc.sim_time_s, 60.0)


def test_a_restored_plc_continues_its_physics_in_the_safe_state():
    scenario = load_scenario('q3_plug', P)
    plc = PlcProcess(P, scenario, speed=60.0, watchdog_s=100.0)
    plc.write_setpoints({0: 4800.0}, 0.0)
    plc.advance_to(15.0)          # 15 min: the plug (10 min) fired
    saved = plc.state()
    again = PlcProcess(P, scenario, speed=60.0, start_wall_s=100.0)
    again.restore(saved, 100.0)
    assert again.mode == SAFE and again.setpoints_kg_min == [0.0] * P.n_flows
    assert_allclose(again.sim_time_s, plc.sim_time_s)
    assert_allclose(again.line.levels_m, plc.line.levels_m, atol=0)
    again.write_setpoints({j: 4500.0 for j in range(4)}, 100.0)
    again.advance_to(101.0)
    assert again.snapshot().delivered_kg_min[3] == 3500.0, 'the plug is still there'
    with pytest.raises(ValueError, match='tanks'):
        PlcProcess(LineParams(n_tanks=4)).restore(saved, 0.0)
    with pytest.raises(ValueError, match='version'):
        again.restore({'version': 99}, 0.0)


def test_a_lost_transmitter_reads_bad_and_no_number():
    scenario = parse_scenario({'events': [{'t_min': 1, 'kind': 'sensor', 'target': 2,
                                           'mode': 'lost'}]}, P)
    plc = PlcProcess(P, scenario, speed=60.0)
    plc.advance_to(2.0)
    snap = plc.snapshot()
    assert snap.quality == ['good', 'bad', 'good']
    assert math.isnan(snap.levels_m[1]) and snap.true_levels_m[1] == 4.0


# --- the users file -----------------------------------------------------------------------

def test_password_hashes_verify_and_differ_by_salt():
    a, b = plc_users.hash_password('pump'), plc_users.hash_password('pump')
    assert a != b and a.startswith('scrypt$')
    assert plc_users.verify_password('pump', a)
    assert not plc_users.verify_password('pumps', a)
    assert not plc_users.verify_password(None, a)
    assert not plc_users.verify_password('pump', 'garbage')


@pytest.mark.parametrize('entry, why', [
    ({'password': 'x', 'role': 'operator'}, 'plaintext'),
    ({'password_hash': 'HASH', 'role': 'admin'}, 'role'),
    ({'password_hash': 'md5$abc', 'role': 'viewer'}, 'scrypt'),
    ({'password_hash': 'HASH', 'role': 'viewer', 'extra': 1}, 'unknown'),
    ('operator', 'mapping')])
def test_a_bad_users_file_is_refused_naming_the_user(entry, why):
    good = plc_users.hash_password('x')
    if isinstance(entry, dict) and entry.get('password_hash') == 'HASH':
        entry = dict(entry, password_hash=good)
    with pytest.raises(plc_users.UsersError, match=why) as info:
        plc_users.parse_users({'carol': entry}, 'users.yaml')
    assert "'carol'" in str(info.value)


def test_authenticate_by_name_password_and_role():
    users = plc_users.parse_users({
        'op': {'password_hash': plc_users.hash_password('a'), 'role': 'operator'},
        'eye': {'password_hash': plc_users.hash_password('b'), 'role': 'viewer'}})
    assert plc_users.authenticate(users, 'op', 'a').may_write
    assert not plc_users.authenticate(users, 'eye', 'b').may_write
    assert plc_users.authenticate(users, 'op', 'b') is None
    assert plc_users.authenticate(users, 'nobody', 'a') is None
    assert plc_users.authenticate(users, None, None) is None


# --- the tag map --------------------------------------------------------------------------

def test_the_default_tag_map_names_the_simulator_nodes():
    tags = load_tag_map('').for_line(3, 2)
    assert tags.levels == tuple(f'ns=2;s=TankLine.Tank{i}.Level' for i in (1, 2, 3))
    assert tags.setpoints[0] == 'ns=2;s=TankLine.Flow0.Setpoint' and len(tags.setpoints) == 4
    assert tags.sim_time == 'ns=2;s=TankLine.SimTime'
    assert set(tags.status) == {'mode', 'watchdog_s', 'speed', 'tank_count'}


def test_a_tag_map_with_lists_and_full_node_ids():
    data = {'sim_time': 'ns=3;i=1000', 'tanks': {'level': ['ns=3;i=1', 'ns=3;i=2']},
            'flows': {'setpoint': ['ns=3;s=a', 'ns=3;s=b', 'ns=3;s=c'],
                      'delivered': 'ns=3;s=fq{j}'}}
    tags = parse_tag_map(data).for_line(2, None)
    assert tags.levels == ('ns=3;i=1', 'ns=3;i=2') and tags.true_levels is None
    assert tags.delivered == ('ns=3;s=fq0', 'ns=3;s=fq1', 'ns=3;s=fq2')
    with pytest.raises(TagMapError, match='needs 3'):
        parse_tag_map(data).for_line(3, None)


@pytest.mark.parametrize('change, why', [
    ({'sim_time': 7}, 'sim_time'),
    ({'tanks': {}}, 'missing'),
    ({'tanks': {'level': 's=x{k}'}}, 'template'),
    ({'flows': {'setpoint': 'nonsense', 'delivered': 's=d{j}'}}, 'not a NodeId'),
    ({'colour': 'red'}, 'unknown'),
    ({'status': {'mood': 's=m'}}, 'unknown')])
def test_a_bad_tag_map_is_refused_naming_the_entry(change, why):
    data = {'namespace': 'urn:x', 'sim_time': 's=t', 'tanks': {'level': 's=h{i}'},
            'flows': {'setpoint': 's=q{j}', 'delivered': 's=d{j}'}}
    data.update(change)
    with pytest.raises(TagMapError, match=why):
        parse_tag_map(data, 'map.yaml')


# --- the plant node's I/O rules -----------------------------------------------------------

@pytest.mark.parametrize('code, quality', [
    (0x00000000, contract.READING_GOOD),            # Good
    (0x40000000, contract.READING_UNCERTAIN),       # Uncertain
    (0x408F0000, contract.READING_UNCERTAIN),       # UncertainEngineeringUnitsExceeded
    (0x808B0000, contract.READING_BAD),             # BadSensorFailure
    (0x80000000, contract.READING_BAD)])            # Bad
def test_status_codes_map_to_the_reading_quality(code, quality):
    assert quality_of(code) == quality


def test_a_bad_reading_carries_no_level():
    read = PlcRead.of(60.0, [(4.0, 0), (3.9, 0x808B0000), (None, 0), (4.1, 0x40000000)],
                      [4500.0] * 5)
    assert read.qualities == (contract.READING_GOOD, contract.READING_BAD,
                              contract.READING_BAD, contract.READING_UNCERTAIN)
    assert read.levels_m[0] == 4.0 and read.levels_m[3] == 4.1
    assert math.isnan(read.levels_m[1]) and math.isnan(read.levels_m[2])
    assert read.known_levels_m == read.levels_m, 'no truth: the readings'


def test_samples_follow_the_plc_clock_and_count_the_skipped():
    sampler = PlcSampler(10.0)
    assert sampler.due(35.0) == 3, 'the first read: the sample its SimTime is in'
    assert sampler.due(39.9) is None
    assert sampler.due(40.0) == 4
    assert sampler.due(80.0) == 8 and sampler.skipped == 3
    assert sampler.due(85.0) is None and sampler.k == 8


def test_a_link_is_lost_on_failure_or_silence():
    watch = LinkWatch(sample_period_s=1.0)
    assert watch.state == CONNECTING
    assert not watch.failed('refused'), 'never connected: not a loss'
    assert watch.state == CONNECTING and watch.losses == 0
    assert watch.read(10.0) and watch.state == ACTIVE
    assert not watch.check(10.0 + STALE_SAMPLES - 0.01)
    assert watch.check(10.0 + STALE_SAMPLES + 0.01) and watch.state == LOST
    assert watch.losses == 1 and 'no answer' in watch.reason
    assert watch.read(20.0), 'back up'
    assert watch.failed('closed') and watch.losses == 2


def read_of(plc, writes):
    """What the plant node reads of ``plc``'s address space after a scan or a write, with
    ``writes`` setpoint writes done before the read was sent."""
    snap = plc.snapshot()
    return PlcRead.of(snap.sim_time_s, [(h, 0) for h in snap.levels_m],
                      snap.delivered_kg_min, snap.true_levels_m, snap.mode, writes)


def test_after_a_safe_state_the_first_sample_is_on_the_rewritten_setpoints():
    """A hang outlasts the watchdog: the valves close and the levels hold. Back, the node
    rewrites the old setpoints; the sample it takes must deliver them, not the closed
    valves (stations that tracked those would restart from 0: the matrix's plc rows)."""
    plc = PlcProcess(P, speed=60.0, watchdog_s=0.5)
    before = [4500.0] * P.n_flows
    plc.write_setpoints(dict(enumerate(before)), 1.0)
    stale = read_of(plc, writes=1)                   # sent before the hang, answered after
    plc.advance_to(3.0)                              # hung from 1 s on: the watchdog trips
    assert plc.mode == SAFE
    levels = list(plc.snapshot().true_levels_m)
    hold = ReturnHold()
    hold.arm(3.0, timeout_s=1.0, writes=1)
    assert hold.holds(stale, 3.0), 'a read from before the rewrite (mode run) is no sample'
    assert hold.holds(read_of(plc, writes=1), 3.0), 'nor one in the safe state'
    plc.write_setpoints(dict(enumerate(before)), 3.01)
    first = read_of(plc, writes=2)
    assert first.mode == RUN and first.delivered_kg_min == (0.0,) * P.n_flows, \
        "the write's own publication still shows the closed valves' scan"
    assert hold.holds(first, 3.01)
    plc.advance_to(3.02)
    sample = read_of(plc, writes=2)
    assert not hold.holds(sample, 3.02)
    assert_allclose(sample.delivered_kg_min, before, err_msg='the scan on the setpoints')
    assert_allclose(sample.known_levels_m, levels, atol=1e-9,
                    err_msg='balanced flows: the levels the safe state held')
    assert not hold.holds(stale, 3.03), 'disarmed: every read samples again'


def test_a_plc_that_does_not_take_the_setpoints_back_stops_the_hold_at_its_timeout():
    plc = PlcProcess(P, speed=60.0, watchdog_s=0.5)
    plc.write_setpoints({0: 4500.0}, 1.0)
    plc.advance_to(3.0)
    hold = ReturnHold()
    hold.arm(3.0, timeout_s=0.2, writes=1)
    assert hold.holds(read_of(plc, writes=1), 3.19)
    assert not hold.holds(read_of(plc, writes=1), 3.2), \
        'the line goes on with what the PLC delivers'


def test_the_feed_samples_once_started_and_on_the_plc_clock():
    feed = PlcFeed(dt_s=10.0, sample_period_s=1.0)
    read = PlcRead.of(35.0, [(4.0, 0)] * 3, [4500.0] * 4, mode=RUN)
    act = feed.poll((0.0, read), 0.0, writes=0, sampling=False)
    assert act.sample is None and act.read is read and feed.watch.state == ACTIVE, \
        'before the start the PLC runs on its own: no sample'
    assert not (act.back or act.lost or act.entered_safe or act.left_safe)
    assert feed.mode == RUN
    assert feed.poll((0.5, read), 0.5, 0, sampling=True).sample == 3, \
        'the first sample: the one due at the start'
    later = PlcRead.of(39.9, [(4.0, 0)] * 3, [4500.0] * 4, mode=RUN)
    assert feed.poll((0.9, later), 0.9, 0, True).sample is None, 'sample 3 still'
    assert feed.poll(None, 1.0, 0, True) == FeedAction(), 'no read, the link still fresh'


def test_the_feed_after_a_loss_samples_the_scan_on_the_rewritten_setpoints():
    """The link goes silent, the PLC's watchdog trips; back, the feed arms the hold (the
    node rewrites the setpoints) and the line's next sample is a scan on them."""
    dt_s = 6.0                                       # 0.1 wall s at x60
    plc = PlcProcess(P, speed=60.0, watchdog_s=0.5)
    feed = PlcFeed(dt_s, sample_period_s=0.1)
    before = [4500.0] * P.n_flows
    plc.write_setpoints(dict(enumerate(before)), 0.0)
    plc.advance_to(0.1)
    assert feed.poll((0.1, read_of(plc, writes=1)), 0.1, 1, True).sample == 1
    assert feed.poll(None, 0.2, 1, True).lost == '', 'silent for less than 1.5 samples'
    lost = feed.poll(None, 0.3, 1, True).lost
    assert 'no answer' in lost and feed.watch.state == LOST
    assert feed.poll(None, 0.4, 1, True).lost == '', 'a loss is reported once'
    plc.advance_to(2.0)                              # hung: the watchdog trips at 0.5 s
    back = feed.poll((2.0, read_of(plc, writes=1)), 2.0, 1, True)
    assert back.back and back.entered_safe and back.sample is None, \
        'back in the safe state: rewrite the setpoints, no sample'
    plc.write_setpoints(dict(enumerate(before)), 2.01)   # the node's rewrite
    first = feed.poll((2.01, read_of(plc, writes=2)), 2.01, 2, True)
    assert first.left_safe and not first.back and first.sample is None, \
        "the write's own publication is the closed valves' scan: no sample"
    plc.advance_to(2.05)
    sample = feed.poll((2.05, read_of(plc, writes=2)), 2.05, 2, True)
    assert sample.sample == int(sample.read.sim_time_s // dt_s) == 20
    assert_allclose(sample.read.delivered_kg_min, before, err_msg='the scan on the setpoints')
    assert feed.sampler.skipped == 20 - 1 - 1 and feed.watch.losses == 1


def test_backoff_doubles_to_its_cap_and_resets():
    backoff = Backoff(0.1, 1.0)
    assert_allclose([backoff.next_delay_s() for _ in range(6)], [0.1, 0.2, 0.4, 0.8, 1.0, 1.0])
    backoff.reset()
    assert backoff.next_delay_s() == 0.1


def test_credentials_from_a_file_or_the_environment(tmp_path):
    assert plc_credentials('', {'TANK_PLC_USER': 'op', 'TANK_PLC_PASSWORD': 's'}) == ('op', 's')
    assert plc_credentials('', {}) == (None, None)
    path = tmp_path / 'cred.yaml'
    path.write_text('user: op\npassword: s3\n')
    assert plc_credentials(str(path), {'TANK_PLC_USER': 'x'}) == ('op', 's3')
    path.write_text('user: op\n')
    with pytest.raises(CredentialsError, match='password'):
        plc_credentials(str(path), {})
    with pytest.raises(CredentialsError, match='credentials_file'):
        plc_credentials(str(tmp_path / 'missing.yaml'), {})


# --- the record of a line against a PLC: gaps where the link was down -----------------------

def feed(assembler, k, dt_s=10.0):
    """Everything of sample k (levels, conditions, truth, disturbances) and the applied flows
    the plant publishes with it (over the interval that ends at k)."""
    t_s = k * dt_s
    assembler.add_levels(t_s, [4.0] * 3)
    assembler.add_true_levels(t_s, [4.0] * 3)
    assembler.add_disturbances(t_s, [0.0] * 3)
    assembler.add_conditions(t_s, [9000.0] * 4, 4500.0, [4.0] * 3)
    assembler.add_applied(t_s, [4500.0 + k] * 4)
    assembler.add_maxima(t_s, [9000.0] * 4)


@pytest.mark.parametrize('gaps', [False, True])
def test_skipped_samples_are_gaps_only_against_a_plc(gaps):
    from tank_sim.assemble import RecordAssembler
    assembler = RecordAssembler(3, 10.0, gaps=gaps)
    for k in [0, 1, 2, 6, 7, 8, 9, 10]:       # 3, 4 and 5 skipped: the link was down
        feed(assembler, k)
    if not gaps:
        assert not assembler.complete(10)
        assert assembler.missing(10) == 'applied flows of sample 3'
        return
    assert assembler.complete(10), assembler.missing(10)
    # Row 2 needs the flows delivered up to sample 3, which never came: a gap too.
    assert assembler.gap_samples(10) == [2, 3, 4, 5]
    record = assembler.build('src_tracking', 'q3_plug', 10)
    assert_allclose(record.t_min, [k * 10.0 / 60.0 for k in (0, 1, 6, 7, 8, 9)])
    assert_allclose(np.array(record.flows)[:, 0], [4501, 4502, 4507, 4508, 4509, 4510],
                    err_msg='row k: the flows delivered up to k+1')
    from tank_sim.metrics import compute_metrics
    assert_allclose(compute_metrics(record)['duration_min'], 10 * 10.0 / 60.0,
                    err_msg='the duration is the last row\'s end, gaps or not')
