#!/usr/bin/env python3
"""Start the distributed tank-line system, run a scenario, stop it, write the outputs.

    scripts/run_system.py --structure src_bias --compare src_tracking --scenario q3_plug
    scripts/run_system.py --structure src_tracking --scenario q3_plug --realtime --speed 60

Every node runs as its own OS process, resolved the way ``ros2 run`` resolves it (ament
index of the venv, ``lib/<pkg>/<exe>``): the plant, the supervisor, one SRC station per tank
(and the MPC node for ``mpc``). The script waits until every node beats on /diagnostics
and reports that its subscriptions and publishers have matched all their peers, starts the
plant, records levels, flows and conditions from the topics, stops every process with
SIGTERM and writes DIR/timeseries.csv, DIR/metrics.json and DIR/plot.png, as
``simulate.py`` does. Each run uses its own ROS_DOMAIN_ID (unless --domain-id is given) and
localhost-only discovery. Node logs go to DIR/logs/.

The run is a one-host deployment (ros2_lite.api.deployment) built from the arguments and run
by the same code as ``scripts/run_host.py`` runs one host of a deployment file: this script's
process is that host's coordinator (start gate, recording, end of the run, outputs).
"""
import argparse
from dataclasses import dataclass, replace
import json
import os
from pathlib import Path
import shutil
import signal
import sys
import time

from ros2_lite.api.ament import AMENT_PREFIX_PATH, command_for, resolve_executable
from ros2_lite.api.deployment import (Deployment, DeploymentError, DISCOVERY_VARIABLES,
                                      discovery_environment, Discovery, Host, NodeSpec)
from ros2_lite.api.domain import unique_domain_id
from ros2_lite.api.processes import DEAD, LOST, ManagedProcess, ProcessGroup, RESTARTED
from ros2_lite.api.respawn import NO_RESPAWN, RespawnPolicy

from tank_msgs_py import codec, contract, redundancy
from tank_msgs_py.contract import ERROR, OK, STALE, Structure, STRUCTURES
from tank_msgs_py.pace import heartbeat_period_s
from tank_msgs_py.param_table import LINE_PARAMETERS
from tank_plant.model import LineParams
from tank_plant.scenario import load_scenario, resolve_scenario, ScenarioError
from tank_sim import disturbance_options
from tank_sim.closed_loop import DEFAULT_DURATION_MIN
from tank_sim.assemble import RecordAssembler
from tank_sim.faults import FaultLog
from tank_sim.outputs import write_outputs
from tank_sim.recording import feed, recorded_topics, RecorderDrain
from tank_supervisor.health import LineHealth, setpoint_owner, unmatched_endpoints

#: Wall seconds for the nodes of a host to be up (beating) and matched: at least
#: READY_TIMEOUT_S, and READY_S_PER_NODE per node it starts (a 50-tank line is 53 processes
#: that import rclpy and discover each other on 2 cores: 60-90 s on the CI machine).
READY_TIMEOUT_S = 60.0
READY_S_PER_NODE = 3.0
#: Wall seconds for the plant's heartbeat after the last sample to reach this process.
END_REPORT_S = 60.0
#: Wall seconds per node for the whole line to stop on SIGTERM before it is killed.
STOP_S_PER_NODE = 0.25


class RunFailed(RuntimeError):
    """The system did not run to the end (the message says which node and why)."""


def node_specs(structure, args, params, scenario_path, dt_s, scenario=None):
    """(name, package, executable, parameters) of every process of one run.

    Every node gets the same line parameters (tank_msgs_py.param_table.LINE_PARAMETERS),
    so each builds the same model of the line (the controllers with the model areas).
    The plant gets the scenario's measurement noise, the supervisor --unmeasured.
    """
    n = args.tanks
    common = dict(params.parameters(), dt_s=dt_s, use_sim_time=True)
    plant = dict(common, mode='realtime' if args.realtime else 'lockstep', speed=args.speed,
                 duration_min=args.duration, autostart=False,
                 lockstep_timeout_s=args.lockstep_timeout)
    if scenario is not None and scenario.noise_m:
        plant.update(noise_m=scenario.noise_m, seed=scenario.seed)
    supervisor = dict(common, structure=structure, scenario=str(scenario_path),
                      with_mpc=structure is Structure.MPC,
                      fallback_on_lost_mpc=bool(args.realtime))
    if getattr(args, 'unmeasured', False):
        supervisor['unmeasured'] = True
    # The real-time deadlines (neighbour_timeout_s, takeover_s, conditions_timeout_s) are
    # not given: every node derives them from the plant's pace (tank_msgs_py.pace), as a
    # node started by hand does.
    station = dict(common, structure=structure if structure.is_src else contract.DEFAULT_FALLBACK)
    specs = [('plant', 'tank_plant', 'plant_node', plant),
             ('supervisor', 'tank_supervisor', 'supervisor_node', supervisor)]
    # Without --standby the nodes get exactly the parameters they had before the standbys.
    standby = getattr(args, 'standby', False)
    roles = redundancy.ROLES if standby else (redundancy.PRIMARY,)
    if standby:
        supervisor['with_standbys'] = True

    def member(parameters, role):
        return dict(parameters, role=role) if standby else dict(parameters)
    specs += [(redundancy.member_name(contract.station_name(i), role), 'tank_src_controllers',
               'src_node', member(dict(station, tank=i), role))
              for i in range(1, n + 1) for role in roles]
    if structure is Structure.MPC:
        mpc = dict(common, **dict(args.mpc_param))
        specs += [(redundancy.member_name('mpc', role), 'tank_mpc', 'mpc_node',
                   member(mpc, role)) for role in roles]
    return specs


PACKAGES = {'plant_node': 'tank_plant', 'supervisor_node': 'tank_supervisor',
            'src_node': 'tank_src_controllers', 'mpc_node': 'tank_mpc'}


def line_deployment(structure, args, params, scenario_path, dt_s, domain_id,
                    scenario=None) -> Deployment:
    """The one-host deployment of a run of this script (localhost discovery)."""
    nodes = tuple(NodeSpec(name, package, executable, parameters)
                  for name, package, executable, parameters in
                  node_specs(structure, args, params, scenario_path, dt_s, scenario))
    if getattr(args, 'live', None) is not None:
        # The live view: one more node, respawned like the others, outside the line's health.
        nodes += (NodeSpec('foxglove_bridge', 'tank_foxglove', 'foxglove_bridge',
                           dict(params.parameters(), dt_s=dt_s, port=args.live),
                           watched=False),)
    policy = NO_RESPAWN if args.no_respawn else RespawnPolicy(
        restart='on-failure', respawn_delay_s=args.respawn_delay, max_restarts=args.max_restarts)
    return Deployment(hosts=(Host('localhost', nodes, coordinator=True),),
                      discovery=Discovery(domain_id=domain_id), respawn=policy,
                      name=f'run_system_{structure}')


@dataclass(frozen=True)
class LineRun:
    """What the coordinator of a deployment runs: read from its plant's and supervisor's
    parameters (the nodes' own defaults where the deployment gives none)."""

    structure: Structure
    scenario: object            # tank_plant.scenario.Scenario
    params: LineParams
    dt_s: float
    duration_min: float
    realtime: bool
    speed: float

    @property
    def steps(self) -> int:
        return int(round(self.duration_min * 60.0 / self.dt_s))


def line_run(deployment: Deployment) -> LineRun:
    """The line run of ``deployment``; DeploymentError if it has no single plant/supervisor."""
    found = {}
    for executable in ('plant_node', 'supervisor_node'):
        nodes = deployment.nodes_by_executable(executable)
        if len(nodes) != 1:
            raise DeploymentError(f'{deployment.name}: the coordinator needs exactly one '
                                  f'{executable} in the deployment, found {len(nodes)}')
        found[executable] = nodes[0].parameters
    plant, supervisor = found['plant_node'], found['supervisor_node']
    line = dict({p.name: p.default for p in LINE_PARAMETERS}, **plant)
    try:
        params = LineParams.from_parameters(line)
        structure = Structure.parse(str(supervisor.get('structure', Structure.SRC_BIAS)))
        scenario = load_scenario(str(supervisor['scenario']), params)
    except KeyError:
        raise DeploymentError(f'{deployment.name}: the supervisor needs a scenario '
                              'parameter') from None
    except (ValueError, ScenarioError) as exc:
        raise DeploymentError(f'{deployment.name}: {exc}') from None
    if plant.get('autostart', True) is not False:
        raise DeploymentError(f'{deployment.name}: the plant needs autostart: false, so that '
                              'it waits for the start gate of the coordinator')
    duration_min = float(plant.get('duration_min', 0.0))
    if not duration_min > 0.0:
        raise DeploymentError(f'{deployment.name}: the plant needs duration_min > 0 for the '
                              'run to end')
    return LineRun(structure, scenario, params, float(line['dt_s']), duration_min,
                   plant.get('mode', 'lockstep') == 'realtime', float(plant.get('speed', 1.0)))


def join_graph(env: dict) -> None:
    """Make this process join the graph of its children (before its first ROS context)."""
    for key in DISCOVERY_VARIABLES + (AMENT_PREFIX_PATH,):
        if key in env:
            os.environ[key] = env[key]
        else:
            os.environ.pop(key, None)


def start_host(deployment: Deployment, host_name: str, out: Path, log_dir: Path,
               log_prefix: str = '', state_dir: Path | None = None) -> ProcessGroup:
    """Start the processes of one host of ``deployment`` in a ProcessGroup (respawned by the
    deployment's policy, DIR/processes.json). With ``state_dir`` each node saves its
    checkpoint there (``state_file``) and continues from it when it is respawned; the
    directory is emptied first, as checkpoints of another run must not be continued from.
    """
    if state_dir is not None:
        shutil.rmtree(state_dir, ignore_errors=True)
        state_dir.mkdir(parents=True)
        host = deployment.host(host_name)
        # The line's nodes; tools (watched: false) keep no state of the line.
        nodes = tuple(replace(n, parameters=dict(
            {'state_file': str(state_dir / f'{n.name}.json')}, **n.parameters))
            if n.watched else n for n in host.nodes)
        deployment = replace(deployment, hosts=tuple(
            replace(h, nodes=nodes) if h.name == host_name else h for h in deployment.hosts))
    group = ProcessGroup(status_path=out / 'processes.json', policy=deployment.respawn)
    for spec in deployment.host_processes(
            host_name, lambda package, exe: command_for(resolve_executable(package, exe))):
        group.add(ManagedProcess(spec.name, spec.cmd, spec.env,
                                 log_dir / f'{log_prefix}{spec.name}.log'))
    group.start()
    return group


def poll_group(group: ProcessGroup, label: str) -> list:
    """The group's new events, printed; RunFailed when a process is dead for good."""
    events = group.poll()
    for event in events:
        print(f'  {label}: {event}', flush=True)
        if event.kind == DEAD:
            tail = '\n'.join(group[event.name].output().splitlines()[-5:])
            raise RunFailed(f'{event.name} exited with status {event.exit_code} '
                            f'({event.reason}):\n{tail}')
    return events


def serve(deployment: Deployment, host_name: str, out: Path, log_dir: Path,
          state_dir: Path | None = None) -> None:
    """Start, watch and respawn a host's processes until SIGTERM or SIGINT (not a coordinator:
    the coordinator's host gates the start and ends the run)."""
    stop = []
    previous = {sig: signal.signal(sig, lambda *_: stop.append(True))
                for sig in (signal.SIGTERM, signal.SIGINT)}
    group = None
    try:
        group = start_host(deployment, host_name, out, log_dir, state_dir=state_dir)
        print(f'  {host_name}: started {", ".join(p.name for p in group)}', flush=True)
        while not stop:
            poll_group(group, host_name)
            time.sleep(0.05)
    finally:
        if group is not None:
            group.stop_all(timeout_s=max(group.stop_timeout_s, STOP_S_PER_NODE * len(group)))
        for sig, handler in previous.items():
            signal.signal(sig, handler)


#: The recorder's process and heartbeat name (processes.json, the line's health).
RECORDER = 'bag_record'


def recorder_process(line, bag_dir, storage, log_path, env):
    """`ros2 bag record` of every system topic, and the topics it must be subscribed to."""
    n_tanks, structure = line.params.n_tanks, line.structure
    topics = recorded_topics(n_tanks)
    ros2 = str(Path(sys.executable).parent / 'ros2')
    # It beats on /diagnostics as every node does, so a hung recorder is seen too.
    period_s = heartbeat_period_s((line.dt_s, line.speed) if line.realtime else None)
    cmd = [ros2, 'bag', 'record', '-o', str(bag_dir), '-s', storage, '--heartbeat', RECORDER,
           '--heartbeat-period', f'{period_s:g}'] + topics
    # Topics with a publisher from the start; command topics get one only when used.
    needed = [contract.CLOCK_TOPIC, contract.LEVELS, contract.TRUE_LEVELS,
              contract.APPLIED_FLOWS, contract.APPLIED_MAXIMA, contract.DISTURBANCES,
              contract.CONDITIONS, contract.EVENTS, contract.STRUCTURE, contract.FLOW_SETPOINTS]
    if structure is Structure.MPC:
        needed += [contract.MPC_DIAGNOSTICS, contract.MPC_STATUS, contract.MPC_ESTIMATE]
    else:
        needed += [contract.tank_topic(i) for i in range(1, n_tanks + 1)]
    return ManagedProcess(RECORDER, cmd, env, log_path), needed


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
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from std_msgs.msg import Empty, Float64MultiArray, String
    from tank_msgs_py.ros_diagnostics import matched_endpoints
    from tank_msgs_py.ros_qos import topic_qos

    structure, params, dt_s, steps = line.structure, line.params, line.dt_s, line.steps
    limits = codec.LineLimits.of(params)
    assembler = RecordAssembler(params.n_tanks, dt_s)
    env = discovery_environment(deployment.discovery)
    # The coordinator watches the line as the supervisor does (same pure LineHealth), every
    # node of every host, so a lost supervisor is seen too; faults go to metrics.json.
    node_names = [n.name for n in deployment.nodes if n.watched]
    health = LineHealth(node_names + ([RECORDER] if opts.record else []), params.n_tanks, dt_s)
    faults = FaultLog(watched_by_health=health.expected)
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
                            (contract.EVENTS, String)):
        def callback(msg, topic=topic):
            # Every message is validated before it is used: bad input is logged, not fatal.
            try:
                feed(assembler, limits, topic, msg.data)
                if topic == contract.CONDITIONS:
                    newest['structure'] = str(codec.unpack_conditions(msg.data,
                                                                      limits).structure)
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

    plant_report = {}
    recorder_drain = RecorderDrain()
    # Each node's matched endpoints, from its newest heartbeat (its own participant's view).
    endpoints = {}

    def on_diagnostics(msg):
        now = time.monotonic()
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            health.heard(status.name, now, status.level[0], status.message, values)
            if not started and status.name in node_names:
                if contract.MATCHED_PUBLISHERS in values:
                    endpoints[status.name] = (
                        json.loads(values[contract.MATCHED_PUBLISHERS]),
                        json.loads(values[contract.MATCHED_SUBSCRIPTIONS]))
            if status.name == 'plant':
                # The plant counts the samples it integrated without a fresh setpoint, and
                # those whose setpoints came from two publishers.
                plant_report.update(values)
            elif status.name == RECORDER:
                recorder_drain.heard(now, values.get('messages'))
    node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS, on_diagnostics,
                             topic_qos(contract.DIAGNOSTICS))
    start_pub = node.create_publisher(Empty, contract.CMD_START, topic_qos(contract.CMD_START))
    external_start = []
    if opts.hold:
        node.create_subscription(Empty, contract.CMD_START, external_start.append,
                                 topic_qos(contract.CMD_START))
    executor = SingleThreadedExecutor()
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
            if event.kind == LOST:
                # Fault times are on time.monotonic(), one clock for all processes here.
                faults.lost(event.name, newest['t_s'], now)
            elif event.kind == RESTARTED:
                faults.restarted(event.name, newest['t_s'])
        if started:
            lost = set(health.lost(now, health.expected))
            for name in health.expected:
                faults.health(name, ERROR if name in lost else OK, newest['t_s'], now)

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
        while unmatched := unmatched_endpoints(
                dict(endpoints, run_system=matched_endpoints(node))):
            watch()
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
    record.stale_setpoint_samples = json.loads(plant_report['stale_setpoint_samples'])
    record.conflicting_setpoint_samples = json.loads(
        plant_report['conflicting_setpoint_samples'])
    print(f'  {structure}: {steps} samples in {wall:.1f} s wall '
          f'({line.duration_min * 60.0 / wall:.0f}x real time)')
    return record


def spin_ready(executor, limit=1000) -> None:
    """Run the callbacks that are ready now, without waiting (at most ``limit``)."""
    from rclpy.executors import TimeoutException
    for _ in range(limit):
        try:
            handler, _entity, _node = executor.wait_for_ready_callbacks(timeout_sec=0.0)
        except TimeoutException:
            return
        handler()


def key_value(text):
    name, sep, value = text.partition(':=')
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected NAME:=VALUE, got '{text}'")
    return name, value


class StopRequest:
    """SIGTERM and Ctrl-C (SIGINT) ask a run to stop; the run stops at its next look.

    Installed before rclpy.init(), whose own handlers shut the context down and then call
    it; without it, rclpy passes SIGTERM on to the default action and this process dies
    with its children still running. It only notes the request: :meth:`check`, at the top
    of every wait of the run (``watch``), raises KeyboardInterrupt there, so that the nodes
    are stopped by the ``finally`` of the run. An exception raised from the signal handler
    itself lands at whatever bytecode runs, inside rclpy too: seen here as a Task half
    built, a timer made on a context already shut down, a stop that did not return.
    """

    def __init__(self):
        self.requested = False

    def install(self) -> None:
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, self._on_signal)

    def _on_signal(self, _signum, _frame) -> None:
        self.requested = True

    def check(self) -> None:
        """KeyboardInterrupt if a stop was asked for."""
        if self.requested:
            raise KeyboardInterrupt


#: The run's stop request (one per process: the signal handlers are process-wide).
STOP = StopRequest()


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--structure', required=True, choices=STRUCTURES)
    parser.add_argument('--compare', default='', help='comma-separated structures to overlay')
    parser.add_argument('--scenario', required=True, help='scenario name or YAML path')
    parser.add_argument('--tanks', type=int, default=3)
    parser.add_argument('--duration', type=float, default=None, help='simulated minutes')
    parser.add_argument('--dt', type=float, default=10.0, help='sample time [s]')
    parser.add_argument('--realtime', action='store_true', help='pace to the wall clock')
    parser.add_argument('--speed', type=float, default=1.0, help='real-time speed factor')
    parser.add_argument('--out', type=Path, default=Path('out/system'))
    parser.add_argument('--domain-id', type=int, default=None)
    parser.add_argument('--lockstep-timeout', type=float, default=10.0,
                        help='wall seconds the plant waits for a sample\'s answers')
    parser.add_argument('--timeout', type=float, default=None,
                        help='wall seconds for a whole run (default: from the duration)')
    parser.add_argument('--record', type=Path, default=None,
                        help='record every system topic to this rosbag2 directory '
                             '(DIR/<structure> with --compare)')
    parser.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap')
    parser.add_argument('--mpc-param', type=key_value, action='append', default=[],
                        metavar='NAME:=VALUE',
                        help='a parameter of the MPC node, e.g. formulation:=ipopt (repeatable)')
    parser.add_argument('--no-respawn', action='store_true',
                        help='end the run when a node exits (default: restart it)')
    parser.add_argument('--respawn-delay', type=float, default=0.5,
                        help='seconds before the first restart of a node (then doubled)')
    parser.add_argument('--max-restarts', type=int, default=5,
                        help='restarts of one node before the run gives up')
    parser.add_argument('--hold', action='store_true',
                        help='bring the line up, then wait for /tank_line/cmd/start from '
                             'outside before the first sample (attach tools first)')
    parser.add_argument('--live', type=int, default=None, metavar='PORT',
                        help='serve the topics to Foxglove on ws://127.0.0.1:PORT '
                             '(tank_foxglove; 0: any free port, see its log)')
    parser.add_argument('--standby', action='store_true',
                        help='start a hot standby of every station (and of the MPC): '
                             '<name>_standby, role:=standby; it takes over in real time')
    parser.add_argument('--no-plot', action='store_true')
    disturbance_options.add_arguments(parser)
    args = parser.parse_args(argv)
    args.state_dir = None if args.no_respawn else args.out / 'state'

    structures = [args.structure] + [s for s in args.compare.split(',')
                                     if s and s != args.structure]
    try:
        structures = [Structure.parse(s) for s in structures]
    except ValueError as exc:
        parser.error(str(exc))
    if args.tanks < 1:
        parser.error('--tanks must be at least 1')
    params = LineParams(n_tanks=args.tanks)
    try:
        scenario = disturbance_options.apply(args, load_scenario(args.scenario, params))
        scenario_path = resolve_scenario(args.scenario).resolve()
    except ScenarioError as exc:
        print(f'run_system.py: {exc}', file=sys.stderr)
        return 2
    # The controllers' area (model error) reaches every node as a line parameter.
    params = params.with_model_area(scenario.model_area_m2)
    args.duration = args.duration or scenario.duration_min or DEFAULT_DURATION_MIN
    domain = args.domain_id if args.domain_id is not None else unique_domain_id()
    deployments = [line_deployment(s, args, params, scenario_path, args.dt, domain, scenario)
                   for s in structures]
    # This process joins the same isolated graph as its children.
    join_graph(discovery_environment(deployments[0].discovery))
    log_dir = args.out / 'logs'
    log_dir.mkdir(parents=True, exist_ok=True)
    import rclpy
    from rclpy.executors import ExternalShutdownException
    STOP.install()
    rclpy.init()
    print(f'run_system: {", ".join(structures)} on {scenario.name}, {args.tanks} tanks, '
          f'{args.duration:g} min, {"realtime x%g" % args.speed if args.realtime else "lockstep"},'
          f' ROS_DOMAIN_ID={domain}', flush=True)
    try:
        records = []
        for structure, deployment in zip(structures, deployments):
            bag_dir = None if args.record is None else (
                args.record / structure if len(structures) > 1 else args.record)
            opts = RunOptions(out=args.out, record=bag_dir, storage=args.storage,
                              timeout=args.timeout, state_dir=args.state_dir,
                              log_prefix=f'{structure}_', hold=args.hold)
            records.append(run_once(deployment, 'localhost', line_run(deployment), opts,
                                    log_dir))
    except (RunFailed, DeploymentError) as exc:
        if not STOP.requested:
            print(f'run_system.py: {exc}', file=sys.stderr)
            return 1
        records = None      # a node stopped by the same Ctrl-C (its process group) first
    except (KeyboardInterrupt, ExternalShutdownException):
        records = None
    except Exception:
        if not STOP.requested:
            raise
        records = None      # rclpy used by the run after its handler shut the context down
    finally:
        rclpy.try_shutdown()
    if records is None or STOP.requested:
        # Ctrl-C or SIGTERM: the run's finally stopped the nodes.
        print('run_system.py: interrupted, nodes stopped', file=sys.stderr)
        return 130
    metrics = write_outputs(records, args.out, plot=not args.no_plot)
    for name, m in metrics.items():
        dev = ', '.join(f'{d:.4f}' for d in m['max_abs_level_dev_m'])
        print(f"{scenario.name:>18} {name:>13}: TPM moves after {m['tpm_response_min']} min, "
              f"max |h - h_s| = [{dev}] m, throughput loss {m['throughput_loss_kg']:.0f} kg")
    written = 'timeseries.csv, metrics.json' + ('' if args.no_plot else ', plot.png')
    print(f'wrote {written} in {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
