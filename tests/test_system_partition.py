"""A network partition survived: the primary stations' host cut off for 10 samples, in real time.

Three "hosts" (network namespaces on one bridged subnet, tests/netns_helpers.py), each running
``scripts/run_host.py`` with one deployment file: ``plant`` (plant, supervisor, the bag
recorder; the coordinator), ``stations`` (the primary stations) and ``standbys`` (their hot
standbys, ``role: standby``). At x60 the link of ``stations`` goes down at the bridge for 10
samples and comes back. A q3 plug comes during the partition.

What must hold (issue 10 item 3), from the data:

* the standbys take over: every setpoint of the samples inside the partition comes from a
  ``*_standby`` publisher (the setpoints' layout names the publisher, and the bag keeps it);
* the plug is handled: the TPM moves, the flows end at the plug's capacity;
* no split brain after the heal: the plant counted no sample whose setpoints for one flow
  came from two publishers (``conflicting_setpoint_samples``), before, during and after;
* the bag recorded on the plant's host misses no sample of that host's topics.

And a partial partition (the second test): the primaries' host loses its path to the
standbys' host only. The standbys see none of their partners' answers, but the plant's
receipts of them (contract.SETPOINT_RECEIPTS), so they take no sample over while their
primaries answer, and no valve has two drivers (a standby that answers a sample because its
primary fenced itself under load answers it alone: reported only). It is also the cut's
edge case held for 10 samples: a primary's answer sent as the link goes down can reach the
plant and not its standby.

Needs root for ``ip netns``; where it is missing the test skips, saying why.
"""
import json
import time

import pytest

from netns_helpers import network_for, start_hosts, stop_hosts, unavailable
from tank_launch.deployment import load_deployment
from ros2_lite.api.domain import unique_domain_id
from system_helpers import drivers_in_time, env, read_record
from tank_msgs_py import codec, contract, redundancy
from tank_plant.model import LineParams

WHY_NOT = unavailable()
pytestmark = [pytest.mark.slow, pytest.mark.realtime, pytest.mark.netns,
              pytest.mark.skipif(WHY_NOT is not None,
                                 reason=f'network namespaces unavailable: {WHY_NOT}')]
DT_S = 10.0
SPEED = 60.0
PERIOD_S = DT_S / SPEED
DURATION_MIN = 8.0
CUT_K, CUT_SAMPLES, PLUG_T_MIN = 12, 10, 2.5
#: Samples a late answer's hold takes to settle: one before the end waives the final check.
END_SETTLE_SAMPLES = 6
LIMITS = codec.LineLimits.of(LineParams())
#: The plant host's sample streams, each stamped with the sample.
PLANT_HOST_TOPICS = (contract.LEVELS, contract.APPLIED_FLOWS, contract.APPLIED_MAXIMA,
                     contract.CONDITIONS)


def deployment_text(scenario):
    """The three-host file: real time, every station with a standby on a third host."""
    timeout = 0.5 * PERIOD_S
    takeover = 0.6 * PERIOD_S

    def member(i, role):
        return redundancy.member_name(f'src_tank_{i}', role)

    def stations(role):
        return '\n'.join(
            f'      - {{name: {member(i, role)}, package: tank_src_controllers, '
            f'executable: src_node, parameters: {{structure: src_tracking, tank: {i}, '
            f'neighbour_timeout_s: {timeout:.6f}, takeover_s: {takeover:.6f}, '
            f'role: {role}}}}}' for i in (1, 2, 3))
    return f"""name: partition
discovery:
  domain_id: 44
  range: subnet
respawn: {{restart: on-failure, respawn_delay_s: 0.5, max_restarts: 5}}
parameters:
  n_tanks: 3
  dt_s: {DT_S}
  use_sim_time: true
hosts:
  - name: plant
    address: 10.78.0.1
    coordinator: true
    nodes:
      - name: plant
        package: tank_plant
        executable: plant_node
        parameters: {{mode: realtime, speed: {SPEED}, duration_min: {DURATION_MIN},
                     autostart: false}}
      - name: supervisor
        package: tank_supervisor
        executable: supervisor_node
        parameters: {{structure: src_tracking, scenario: '{scenario}', with_standbys: true,
                     fallback_on_lost_mpc: true}}
  - name: stations
    address: 10.78.0.2
    nodes:
{stations('primary')}
  - name: standbys
    address: 10.78.0.3
    nodes:
{stations('standby')}
"""


def plant_sample(out):
    """The plant's current sample index, from its checkpoint (-1 before the first)."""
    try:
        return int(json.loads((out / 'plant' / 'state' / 'plant.json').read_text())['k'])
    except (OSError, ValueError, KeyError):
        return -1


def wait_for_sample(out, k, process, timeout_s):
    deadline = time.monotonic() + timeout_s
    while plant_sample(out) < k:
        if time.monotonic() > deadline or process.poll() is not None:
            raise AssertionError(f'the plant did not reach sample {k}')
        time.sleep(0.005)


def bag_messages(bag):
    """{topic: [(stamp k, publisher, data, recorded at [ns])]} of the bag's stamped
    Float64MultiArray topics."""
    from pathlib import Path

    from rosbags.highlevel import AnyReader
    from rosbags.typesys import get_typestore, Stores
    out = {}
    with AnyReader([Path(bag)], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        connections = [c for c in reader.connections
                       if c.msgtype == 'std_msgs/msg/Float64MultiArray']
        for connection, at, raw in reader.messages(connections=connections):
            msg = reader.deserialize(raw, connection.msgtype)
            publisher = codec.publisher_of([d.label for d in msg.layout.dim])
            out.setdefault(connection.topic, []).append(
                (round(msg.data[0] / DT_S), publisher, list(msg.data), at))
    return out


def by_standbys(members):
    """Every one of ``members`` (publisher names) is a standby."""
    return all(redundancy.role_of(x) == redundancy.STANDBY for x in members)


def run_partitioned(tmp_path, split, join):
    """Run the three hosts; ``split(network)`` at sample CUT_K, ``join(network)``
    CUT_SAMPLES samples later. Returns (metrics, drivers {(k, j): {publisher}}, late
    answers (likewise), cut_at, healed_at, out directory), after checking that the run
    ended well and that the bag on the plant's host misses no sample of that host's
    topics."""
    scenario = tmp_path / 'partition_plug.yaml'
    scenario.write_text(f'name: partition_plug\ndescription: q3 plug during the partition\n'
                        f'events:\n  - {{t_min: {PLUG_T_MIN}, kind: flow_max, target: 3, '
                        f'value: 3500}}\n')
    path = tmp_path / 'partition.yaml'
    path.write_text(deployment_text(scenario))
    deployment = load_deployment(path)
    out = tmp_path / 'hosts'
    out.mkdir()
    with network_for(deployment) as network:
        processes = start_hosts(network, deployment, path, out, env(), unique_domain_id(),
                                coordinator_args=['--record', out / 'bag'])
        try:
            coordinator = processes['plant']
            wait_for_sample(out, CUT_K, coordinator, timeout_s=180)
            split(network)
            cut_at = plant_sample(out)
            wait_for_sample(out, cut_at + CUT_SAMPLES, coordinator, timeout_s=60)
            join(network)
            healed_at = plant_sample(out)
            code = coordinator.wait(120)
        finally:
            stop_hosts(processes)
    console = (out / 'plant.log').read_text()
    assert code == 0, f'the coordinator exited with {code}:\n{console}'
    metrics = json.loads((out / 'plant' / 'metrics.json').read_text())['src_tracking']
    steps = int(round(DURATION_MIN * 60.0 / DT_S))

    # The bag on the plant's host misses no sample of that host's topics.
    messages = bag_messages(out / 'bag')
    gaps = {topic: sorted(set(range(steps)) - {k for k, _p, _d, _at in messages.get(topic, [])})
            for topic in PLANT_HOST_TOPICS}
    print(f'partition: samples {cut_at}..{healed_at}, stale '
          f'{metrics["stale_setpoint_samples"]}, conflicting '
          f'{metrics["conflicting_setpoint_samples"]}, bag gaps '
          f'{ {t: len(g) for t, g in gaps.items()} }')
    assert all(not g for g in gaps.values()), gaps
    # Who drove each valve, as the bag saw it: an answer recorded after the next sample's
    # levels drove nothing (e.g. a primary's reply sent into the cut link, delivered at the
    # heal; the plant drops answers to past samples).
    levels_at = {k * DT_S: at for k, _p, _d, at in messages[contract.LEVELS]}
    setpoints = []
    for k, publisher, data, at in messages[contract.FLOW_SETPOINTS]:
        t_s, first, flows = codec.unpack_setpoints(data, LIMITS)
        setpoints.append((t_s, first, len(flows), publisher, at))
    drivers, late = drivers_in_time(setpoints, levels_at, DT_S)
    # The valve's view is the plant's count (conflicting_setpoint_samples): which of two
    # answers the plant used, and whether the second came after its step, the recorder's
    # arrival order cannot tell (a second answer that reaches the plant after the step
    # drives nothing). Reported only.
    two = {key: p for key, p in drivers.items() if len(p) > 1}
    print(f'late answers: {sorted(late)}; two answers before the next sample in the bag: '
          f'{sorted(two)}')
    return metrics, drivers, late, cut_at, healed_at, out


def test_partition_of_the_primary_host_standbys_take_over_and_no_split_brain(tmp_path):
    metrics, drivers, late, cut_at, healed_at, out = run_partitioned(
        tmp_path, lambda network: network.cut('stations'),
        lambda network: network.heal('stations'))
    # No split brain, before, during and after the heal; at the cut too, where a primary's
    # last answer can reach the plant and not its standby (the plant's receipt tells it).
    assert metrics['conflicting_setpoint_samples'] == [0, 0, 0, 0], metrics
    taken = {j: min((k for (k, jj), p in drivers.items()
                     if jj == j and k >= cut_at and by_standbys(p)), default=None)
             for j in range(4)}
    print(f'partition at sample {cut_at}: the standbys drove q0..q3 from samples {taken}')
    # The standbys drove every flow of the samples inside the partition.
    inside = range(cut_at + 2, healed_at)
    for k in inside:
        for j in range(4):
            assert by_standbys(drivers.get((k, j), ())), (k, j, drivers)
    assert sum(1 for k in inside for j in range(4) if drivers.get((k, j))) >= \
        4 * (len(inside) - 1), 'the standbys did not drive during the partition'

    # The plug during the partition is handled: the TPM moved, the line reaches the plug's
    # capacity after the heal and ends there. A sample answered late (the machine's load:
    # CI saw 4 samples in a row late, twice, after the heal) holds the valves (the plant's
    # hold) and the line is back in a transient for a few samples; if that happened in the
    # last ones, the end is no evidence either way, and it is only reported.
    assert metrics['tpm_response_min'] is not None, metrics
    record = read_record(out / 'plant' / 'timeseries.csv')

    def at_capacity(flows):
        return (flows[-1] == pytest.approx(3500.0, abs=1e-6)
                and max(abs(q - 3500.0) for q in flows) <= 100.0)
    steps = len(record.flows)
    settled = [k for k in range(healed_at, steps) if at_capacity(record.flows[k])]
    assert settled, f'never at capacity after the heal (sample {healed_at}): {record.flows[-1]}'
    late_at_end = sorted({k for k, _j in late if k >= steps - END_SETTLE_SAMPLES})
    final = record.flows[-1]
    print(f'at capacity after the heal from sample {settled[0]}; final flows {final}; '
          f'late answers in the last {END_SETTLE_SAMPLES} samples: {late_at_end}')
    if not late_at_end:
        assert at_capacity(final), f'not at capacity at the end: {final}'
    assert not metrics['overflow_events'], metrics['overflow_events']


def test_primaries_cut_off_from_their_standbys_only_keep_driving_alone(tmp_path):
    """A partial partition: the link between the primaries' and the standbys' hosts breaks,
    and both still reach the plant. The standbys see none of their partners' answers, but
    the plant's receipts of them: no valve gets two drivers."""
    metrics, drivers, late, cut_at, healed_at, out = run_partitioned(
        tmp_path, lambda network: network.sever('stations', 'standbys'),
        lambda network: network.mend('stations', 'standbys'))
    # Before the receipts: [10, 10, 10, 11], every sample of the sever.
    assert metrics['conflicting_setpoint_samples'] == [0, 0, 0, 0], metrics
    # Reported only: a standby answers a sample when its primary fences itself (a reply
    # later than fence_s under load), and then alone; the count above is the property.
    by_standby = sorted(key for answers in (drivers, late) for key, p in answers.items()
                        if any(redundancy.role_of(x) == redundancy.STANDBY for x in p))
    print(f'severed at samples {cut_at}..{healed_at}: standby answers {by_standby}')
    final = read_record(out / 'plant' / 'timeseries.csv').flows[-1]
    assert final[-1] == pytest.approx(3500.0, abs=1e-6), final
