"""The coordinator of a run: the start gate, the recording, the end of the run.

:func:`run_once` runs on the coordinator host of a deployment (``scripts/run_system.py``'s
one host, or the ``coordinator: true`` host of ``scripts/run_host.py``): it starts that host's
processes, waits until every node of the deployment beats on /diagnostics and has matched its
peers, starts the plant, records the run from the topics (and into a bag), watches the
processes and the line's health (the supervisor's LineHealth), and stops its processes at the
end. It returns the run's record (tank_sim.record).
"""
from __future__ import annotations

from dataclasses import dataclass
import json
from pathlib import Path
import sys
import time

from tank_launch.deployment import Deployment, discovery_environment
from tank_launch.hosts import poll_group, RunFailed, start_host, STOP_S_PER_NODE
from tank_launch.line import LineRun
from tank_launch.processes import LOST, RESTARTED
from tank_launch.recorder import RECORDER, recorder_process
from tank_launch.stop import STOP
from tank_msgs_py import codec, contract
from tank_msgs_py.contract import ERROR, OK, setpoint_owner, STALE
from tank_plant.plc_io import LOST as LINK_LOST     # the link state that is a fault
from tank_sim.assemble import RecordAssembler
from tank_sim.faults import FaultLog
from tank_sim.recording import feed, RecorderDrain
from tank_supervisor.health import LineHealth, unmatched_endpoints

#: The PLC's name in metrics.json's faults, and the plant heartbeat's key for its link.
PLC, PLC_LINK = 'plc', 'plc_link'

#: Wall seconds for the nodes of a host to be up (beating) and matched: at least
#: READY_TIMEOUT_S, and READY_S_PER_NODE per node it starts (a 50-tank line is 53 processes
#: that import rclpy and discover each other on 2 cores: 60-90 s on the CI machine).
READY_TIMEOUT_S = 60.0
READY_S_PER_NODE = 3.0
#: Before the start, discovery that has made no progress this long [s], held up by a few nodes,
#: restarts those nodes once (below READY_TIMEOUT_S: they then have the rest to match).
DISCOVERY_RESTART_S = 20.0
#: Wall seconds for the plant's heartbeat after the last sample to reach this process.
END_REPORT_S = 60.0


@dataclass(frozen=True)
class RunOptions:
    """How the coordinator runs: outputs in ``out``, the bag (None: none), the run's wall
    limit (None: from the duration), node checkpoints in ``state_dir`` (None: none);
    ``hold``: bring the line up, then wait for /tank_line/cmd/start from outside."""

    out: Path
    record: Path | None = None
    storage: str = 'mcap'
    timeout: float | None = None
    state_dir: Path | None = None
    log_prefix: str = ''
    hold: bool = False


def run_once(deployment: Deployment, host_name: str, line: LineRun, opts: RunOptions,
             log_dir: Path):
    """Run ``line`` as the coordinator on host ``host_name`` of ``deployment``; its record.

    Starts this host's processes, waits until every node of the deployment (on any host)
    beats and has matched its peers, starts the plant, records the run from the topics and
    stops this host's processes at the end.
    """
    from diagnostic_msgs.msg import DiagnosticArray
    import rclpy
    from rclpy.node import Node
    from std_msgs.msg import Empty, Float64MultiArray, String
    from tank_msgs_py.line_executor import LineExecutor
    from tank_msgs_py.ros_diagnostics import matched_endpoints, status_level
    from tank_msgs_py.ros_qos import topic_qos

    structure, params, dt_s, steps = line.structure, line.params, line.dt_s, line.steps
    limits = codec.LineLimits.of(params)
    env = discovery_environment(deployment.discovery)
    # The coordinator watches the line as the supervisor does (same pure LineHealth), every
    # node of every host, so a lost supervisor is seen too; faults go to metrics.json.
    node_names = [n.name for n in deployment.nodes if n.watched]
    # A process's loss is the loss of every node it holds (a container's several).
    held = {}
    for spec in deployment.host(host_name).nodes:
        held.setdefault(deployment.process_of(spec.name), []).append(spec.name)
    health = LineHealth(node_names + ([RECORDER] if opts.record else []), params.n_tanks, dt_s)
    # Against a PLC (the plant's backend opcua) the PLC is a member of the line whose loss
    # is a fault too: the plant's heartbeat says how its link is (tank_plant.plc_io).
    plc_plant = [n.name for n in deployment.nodes_by_executable('plant_node')
                 if n.parameters.get('backend') == 'opcua']
    faults = FaultLog(watched_by_health=list(health.expected) + ([PLC] if plc_plant else []))
    # A PLC's clock runs on while its link is down: the samples it passed are gaps.
    assembler = RecordAssembler(params.n_tanks, dt_s, gaps=bool(plc_plant))
    newest = {'t_s': 0.0, 'structure': str(structure)}

    node = Node('run_system_recorder')
    for topic, msg_type in ((contract.LEVELS, Float64MultiArray),
                            (contract.TRUE_LEVELS, Float64MultiArray),
                            (contract.DISTURBANCES, Float64MultiArray),
                            (contract.APPLIED_FLOWS, Float64MultiArray),
                            (contract.APPLIED_MAXIMA, Float64MultiArray),
                            (contract.CONDITIONS, Float64MultiArray),
                            (contract.FLOW_SETPOINTS, Float64MultiArray),
                            (contract.MPC_DIAGNOSTICS, Float64MultiArray),
                            (contract.EVENTS, String),
                            (contract.ALARM_EVENTS, String),
                            (contract.ALARMS_ACTIVE, String)):
        def callback(msg, topic=topic):
            # Every message is validated before it is used: bad input is logged, not fatal.
            try:
                feed(assembler, limits, topic, msg.data)
                if topic == contract.CONDITIONS:
                    _t_s, conditions = codec.unpack_conditions(msg.data, limits)
                    newest['structure'] = str(conditions.structure)
                elif topic == contract.FLOW_SETPOINTS:
                    t_s, first, flows = codec.unpack_setpoints(msg.data, limits)
                    owner = setpoint_owner(first, len(flows), params.n_tanks)
                    if owner is not None:
                        health.answered(owner, t_s)
            except (codec.InvalidMessage, ValueError, KeyError) as exc:
                node.get_logger().error(f'recorder ignored {topic}: {exc}',
                                        throttle_duration_sec=1.0)
                return
            if topic == contract.LEVELS and msg.data[0] > newest['t_s']:
                health.new_sample(msg.data[0], newest['structure'])
                newest['t_s'] = msg.data[0]
        node.create_subscription(msg_type, topic, callback, topic_qos(topic))

    plant_report, alarm_report = {}, {}
    recorder_drain = RecorderDrain()
    # Each node's matched endpoints, from its newest heartbeat (its own participant's view).
    endpoints = {}

    def on_diagnostics(msg):
        now = time.monotonic()
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            health.heard(status.name, now, status_level(status), status.message, values)
            if not started and status.name in node_names:
                if contract.MATCHED_PUBLISHERS in values:
                    endpoints[status.name] = (
                        json.loads(values[contract.MATCHED_PUBLISHERS]),
                        json.loads(values[contract.MATCHED_SUBSCRIPTIONS]))
            if status.name == 'plant':
                # The plant counts the samples it integrated without a fresh setpoint, and
                # those whose setpoints came from two publishers.
                plant_report.update(values)
            elif status.name == contract.ALARMS_NODE:
                alarm_report.update(values)
            elif status.name == RECORDER:
                recorder_drain.heard(now, values.get('messages'))
    node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS, on_diagnostics,
                             topic_qos(contract.DIAGNOSTICS))
    start_pub = node.create_publisher(Empty, contract.CMD_START, topic_qos(contract.CMD_START))
    external_start = []
    if opts.hold:
        node.create_subscription(Empty, contract.CMD_START, external_start.append,
                                 topic_qos(contract.CMD_START))
    # The line's executor: its wait set is kept between waits (rclpy's would make a new one
    # for each of the run's messages, which this process takes one by one beside the line).
    executor = LineExecutor()
    executor.add_node(node)

    def watch():
        """Spin once, then follow the processes and the health (RunFailed if one is dead);
        KeyboardInterrupt once a stop was asked for (StopRequest)."""
        STOP.check()
        try:
            executor.spin_once(timeout_sec=0.02)
            # spin_once runs one callback: drain what is ready, or heartbeats queue up
            # behind the data streams and the health sees nodes stale that are not.
            spin_ready(executor)
        except Exception:
            # rclpy's signal handler shuts the context down before ours notes the request:
            # the spin fails (ExternalShutdownException, an invalid context) first.
            if STOP.requested or not rclpy.ok():
                raise KeyboardInterrupt from None
            raise
        now = time.monotonic()
        for event in poll_group(group, structure):
            for name in held.get(event.name, [event.name]):
                if event.kind == LOST:
                    # Fault times are on time.monotonic(), one clock for all processes here.
                    faults.lost(name, newest['t_s'], now)
                elif event.kind == RESTARTED:
                    faults.restarted(name, newest['t_s'])
        if started:
            lost = set(health.lost(now, health.expected))
            plc_down = plant_report.get(PLC_LINK) == LINK_LOST
            for name in health.expected:
                down = name in lost
                if name in plc_plant and plc_down and \
                        health.state(name, now).level != STALE:
                    down = False    # the plant node beats: its PLC is what is lost
                faults.health(name, ERROR if down else OK, newest['t_s'], now)
            if plc_plant and PLC_LINK in plant_report:
                faults.health(PLC, ERROR if plc_down else OK, newest['t_s'], now)

    started = False
    group = None
    try:
        group = start_host(deployment, host_name, opts.out, log_dir, opts.log_prefix,
                           opts.state_dir)
        # Ready means beating: a node's heartbeat starts when it spins, after its
        # constructor (the MPC builds its solver there) and its subscriptions are made.
        up_since = time.monotonic()
        ready_s = max(READY_TIMEOUT_S, READY_S_PER_NODE * len(node_names))
        deadline = up_since + ready_s
        while missing := [n for n in node_names if health.state(n, time.monotonic()).level
                          == STALE]:
            watch()
            if time.monotonic() > deadline:
                raise RunFailed(f'nodes not up within {ready_s:g} s: '
                                f'{", ".join(sorted(missing))}')
        # Ready means matched too: every subscription of every node (and of this script) has
        # matched each publisher of its topic among them, and every publisher each
        # subscription, as the node's own participant sees it. Discovery that misses a pair
        # (a participant range too small) stops here with the pairs, not at the first sample.
        seen, stuck_since, restarted = None, time.monotonic(), set()
        while unmatched := unmatched_endpoints(
                dict(endpoints, run_system=matched_endpoints(node))) + [
                    f'{n}: no report of its endpoints' for n in node_names if n not in endpoints]:
            watch()
            # Discovery that makes no progress for DISCOVERY_RESTART_S, held up by a few
            # nodes' own views (seen once in CI: a station's publisher matched none of its 2
            # subscriptions for 60 s while every other endpoint had matched): those nodes are
            # started afresh, once each; a new participant discovers anew.
            if unmatched != seen:
                seen, stuck_since = unmatched, time.monotonic()
            stuck = {deployment.process_of(n) for n in
                     {line.split(' ', 1)[0].rstrip(':') for line in unmatched}
                     & set(node_names)} & {p.name for p in group} - restarted
            if 0 < len(stuck) <= 3 and time.monotonic() - stuck_since > DISCOVERY_RESTART_S:
                for name in sorted(stuck):
                    print(f'warning: {name} has not matched its peers after '
                          f'{DISCOVERY_RESTART_S:g} s: starting it afresh', file=sys.stderr,
                          flush=True)
                    group[name].restart()
                    for node_name in held.get(name, [name]):
                        endpoints.pop(node_name, None)
                    restarted.add(name)
                stuck_since = time.monotonic()
            if time.monotonic() > deadline:
                more = f'\n  ... and {len(unmatched) - 10} more' if len(unmatched) > 10 else ''
                raise RunFailed(f'endpoints not matched within {ready_s:g} s:\n  '
                                + '\n  '.join(unmatched[:10]) + more)
        print(f'  {structure}: {len(node_names)} nodes up and matched after '
              f'{time.monotonic() - up_since:.1f} s', flush=True)
        if opts.record:
            opts.record.parent.mkdir(parents=True, exist_ok=True)
            recorder, needed = recorder_process(line, opts.record, opts.storage,
                                                log_dir / f'{opts.log_prefix}bag_record.log',
                                                env)
            group.add(recorder, start=True)
            # A respawned recorder continues the same bag (the next split file, one
            # metadata.yaml): from now on its command appends.
            recorder.cmd.append('--append')
            deadline = time.monotonic() + READY_TIMEOUT_S
            while not all(f"Subscribed to topic '{t}'" in recorder.output() for t in needed) \
                    or health.state(RECORDER, time.monotonic()).level == STALE:
                watch()
                if time.monotonic() > deadline:
                    raise RunFailed(f'bag recorder not subscribed within {READY_TIMEOUT_S:g}'
                                    f' s:\n{recorder.output()[-2000:]}')
        if opts.hold:
            # Held: someone else starts the line (their tools attached and matched first).
            print(f'  {structure}: holding; start with: ros2 topic pub --once '
                  f'{contract.CMD_START} std_msgs/msg/Empty', flush=True)
            while not external_start:
                watch()
        else:
            start_pub.publish(Empty())
        started = True
        wall_start = time.monotonic()
        last_report = wall_start
        # Real time: the run's own length; lockstep: far more than it ever takes.
        run_s = (line.duration_min * 60.0 / line.speed if line.realtime
                 else 20.0 * line.duration_min)
        wall_limit = opts.timeout or 60.0 + run_s
        while not assembler.complete(steps):
            watch()
            now = time.monotonic()
            if now - last_report >= 5.0:
                done = assembler.last_complete_sample()
                print(f'  {structure}: t = {done * dt_s / 60.0:.0f}/{line.duration_min:g} min '
                      f'({now - wall_start:.0f} s)', flush=True)
                last_report = now
            if now - wall_start > wall_limit:
                raise RunFailed(f'run not complete after {wall_limit:g} s: missing '
                                f'{assembler.missing(steps)}')
        wall = time.monotonic() - wall_start
        # The plant's count of stale samples, from a heartbeat sent after the last sample. A
        # deadline, not a wait: this process drains its subscriptions behind the line (seen
        # here at 50 tanks on 2 cores: the plant's last sample 45 s before the record's).
        deadline = time.monotonic() + END_REPORT_S
        while float(plant_report.get('t_s', -1.0)) < steps * dt_s - 1e-6:
            watch()
            if time.monotonic() > deadline:
                raise RunFailed('no heartbeat of the plant after the last sample')
        # The alarm node's events of the last sample: its beat says it judged it.
        while contract.ALARMS_NODE in node_names and _stamp(alarm_report.get(
                'last_t_s')) < (steps - 1) * dt_s - 1e-6:
            watch()
            if time.monotonic() > deadline:
                print('warning: the alarm node had not judged the last sample after '
                      f'{END_REPORT_S:g} s', file=sys.stderr)
                break
        spin_ready(executor)
        if opts.record:
            # The recorder is stopped once it has written what was sent to it (RecorderDrain).
            end_s, deadline = time.monotonic(), time.monotonic() + 5.0
            while not recorder_drain.drained(end_s):
                watch()
                if time.monotonic() > deadline:
                    print('warning: the recorder kept receiving for 5 s after the run; '
                          'stopping it', file=sys.stderr)
                    break
    finally:
        codes = {}
        if group is not None:
            # The recorder first, so it finalises a complete bag while the nodes are still up.
            if RECORDER in group:
                group.stop(RECORDER, timeout_s=30.0)
            # Dozens of nodes shut their participants down at once on a few cores: give them
            # time, as one killed midway can leave a shared-memory port that wedges later runs.
            codes = group.stop_all(timeout_s=max(group.stop_timeout_s,
                                                 STOP_S_PER_NODE * len(group)))
        executor.shutdown()
        node.destroy_node()
    failed = [(name, c) for name, c in codes.items() if c not in (0, None, -15)]
    if failed:
        print(f'warning: exit codes at stop: {failed}', file=sys.stderr)
    record = assembler.build(structure, line.scenario.name, steps)
    record.faults = faults.as_list()
    gaps = assembler.gap_samples(steps)
    if gaps:
        print(f'  {structure}: {len(gaps)} samples the PLC\'s clock passed while its link was '
              f'down are not in the record ({gaps[0]}..{gaps[-1]})', flush=True)
    record.stale_setpoint_samples = json.loads(plant_report['stale_setpoint_samples'])
    record.conflicting_setpoint_samples = json.loads(
        plant_report['conflicting_setpoint_samples'])
    print(f'  {structure}: {steps} samples in {wall:.3f} s wall '
          f'({line.duration_min * 60.0 / wall:.0f}x real time)')
    return record


def _stamp(text) -> float:
    """A stamp from a heartbeat value ('None' or missing: none yet, -inf)."""
    try:
        return float(text)
    except (TypeError, ValueError):
        return float('-inf')


def spin_ready(executor, limit=1000) -> None:
    """Run the callbacks that are ready now, without waiting (at most ``limit``)."""
    from rclpy.executors import TimeoutException
    for _ in range(limit):
        try:
            handler, _entity, _node = executor.wait_for_ready_callbacks(timeout_sec=0.0)
        except TimeoutException:
            return
        handler()
