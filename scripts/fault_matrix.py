#!/usr/bin/env python3
"""The fault matrix: every node kind killed or hung while the line runs in real time.

Also the container of ``run_system.py --compose`` killed or hung, and the PLC of a line
against the PLC simulator killed, hung or cut off the network (``plc:cut`` needs root: a
network namespace).

    scripts/fault_matrix.py                       # every case, writes docs/reliability.md
    scripts/fault_matrix.py --case src_tank_2:stop --out out/faults

Each case runs scripts/run_system.py in real time (x60, 10 s samples) on a q3 plug that
comes after the fault (at PLUG_T_MIN), recorded to a bag. At FAULT_T_MIN the case either
kills the node (SIGKILL, by a pidfd on the process processes.json names; run_system respawns
it) or stops it
(SIGSTOP for STOP_SAMPLES samples of wall time, then SIGCONT). A fault-free run of the same
structure is the reference. Per case it measures:

* detection: the first report of the node's loss by the line's health (tank_supervisor.health,
  as run_system computes it), in samples and in wall-clock ms after the fault;
* samples without a fresh setpoint, per flow (metrics.json ``stale_setpoint_samples``);
* the largest level deviation from the fault-free run [m];
* the largest flow move in the samples around the node's return, against the largest move of
  the fault-free run in the same samples [kg/min];
* samples missing from the bag (levels of samples 0..N-1 not recorded).

The MPC cases run structure ``mpc`` (the supervisor falls back to ``src_tracking``); all others
``src_tracking``.
"""
import argparse
import json
import os
from pathlib import Path
import signal
import sys
import tempfile
import time

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SCRIPTS = ROOT / 'scripts'
DT_S = 10.0
SPEED = 60.0
DURATION_MIN = 12.0
FAULT_T_MIN = 1.5
#: The plug comes 6.5 simulated min (6.5 s of wall time, 39 samples) after the fault: a
#: respawned node is back before it even on a loaded machine (seen in CI: a station 22
#: samples after its SIGKILL, the MPC more), so the plug is handled by the whole line and
#: the node's return is looked at on a line at rest, in every row alike.
PLUG_T_MIN = 8.0
STOP_SAMPLES = 6
NODES = ('src_tank_1', 'src_tank_2', 'src_tank_3', 'supervisor', 'mpc', 'plant', 'bag_record')
FAULTS = ('kill', 'stop')
#: Two at once: a station with the supervisor, a station with the plant.
PAIRS = ('src_tank_2+supervisor', 'src_tank_3+plant')
#: The container of ``run_system.py --compose`` (tank_launch.line.LINE_CONTAINER), one fault
#: domain: every node but the plant. Its rows kill or hang the container process.
CONTAINER = 'line_container'
CONTAINED = ('supervisor', 'alarms', 'src_tank_1', 'src_tank_2', 'src_tank_3')
#: The line against a PLC (docs/plant_io.md): the PLC simulator killed and restarted from its
#: state file, hung, or cut off the network for CUT_SAMPLES samples (network namespaces, root).
PLC = 'plc'
PLC_FAULTS = ('kill', 'stop', 'cut')
CUT_SAMPLES = 10
#: The PLC rows run longer [simulated min]. The PLC's clock runs free, so the plug acts at
#: its exact SimTime, inside a sample period: the first sample that sees it delivers a
#: part of it (a scan's flow), and the TPM's first move differs from run to run (seen:
#: 3445 to 3500 kg/min for 3500 kg/min; before src_tracking read such a flow as set by the
#: limit, up to 4342, then the unmeasured plug's tens of minutes of feedback: 3392 kg/min
#: 16 min after the plug, in CI); the PI then takes some minutes to bring the line to the
#: plug's capacity. These rows are judged 16 min after the plug.
PLC_DURATION_MIN = 24.0
#: The PLC's watchdog in its rows [wall s]: 3 samples, so that a cut engages its safe state.
PLC_WATCHDOG_S = 3 * DT_S / SPEED
CASES = tuple(f'{node}:{fault}' for node in NODES + PAIRS + (CONTAINER,) for fault in FAULTS) \
    + tuple(f'{PLC}:{fault}' for fault in PLC_FAULTS)
#: Samples after a node's return in which its first moves are looked at.
RESUME_WINDOW = 3

SCENARIO = f"""name: fault_plug
description: A q3 plug at {PLUG_T_MIN:g} min, after the fault of the fault matrix.
events:
  - {{t_min: {PLUG_T_MIN:g}, kind: flow_max, target: 3, value: 3500}}
"""


def structure_of(node):
    return 'mpc' if 'mpc' in node.split('+') else 'src_tracking'


def duration_of(node):
    """A case's run [simulated min]: the PLC rows longer (PLC_DURATION_MIN)."""
    return PLC_DURATION_MIN if node == PLC else DURATION_MIN


def steps_of(node):
    """A case's samples."""
    return int(round(duration_of(node) * 60.0 / DT_S))


def reference_of(node):
    """Which fault-free run a case is compared with: the same structure, same plant."""
    return PLC if node == PLC else structure_of(node)


class PlcNetwork:
    """The PLC in a network namespace of its own, joined to this one by a veth pair; a cut
    drops every packet between them (a blackhole route on each side: the links stay up and
    no error reaches either end, as when a cable or a switch between them fails).

    The pair's /30 is 10.232.<domain_id>.0, so that runs at once (each with its own
    ROS_DOMAIN_ID, 1..232) never give the machine's own namespace one address twice."""

    def __init__(self, domain_id):
        self.outer, self.inner = f'10.232.{int(domain_id)}.1', f'10.232.{int(domain_id)}.2'
        self.ns = f'tlplc{os.getpid()}'
        self.link = f'{self.ns}o'
        self._ip('netns', 'add', self.ns)
        try:
            self._ip('link', 'add', self.link, 'type', 'veth', 'peer', 'name', 'eth0', 'netns',
                     self.ns)
            self._ip('addr', 'add', f'{self.outer}/30', 'dev', self.link)
            self._ip('link', 'set', self.link, 'up')
            self._ip('-n', self.ns, 'addr', 'add', f'{self.inner}/30', 'dev', 'eth0')
            self._ip('-n', self.ns, 'link', 'set', 'eth0', 'up')
            self._ip('-n', self.ns, 'link', 'set', 'lo', 'up')
        except BaseException:
            self.close()
            raise

    @staticmethod
    def _ip(*args, check=True):
        import subprocess
        result = subprocess.run(['ip', *args], capture_output=True, text=True, timeout=30)
        if check and result.returncode != 0:
            raise RuntimeError(f"ip {' '.join(args)}: {result.stderr.strip()}")

    def prefix(self):
        return ['ip', 'netns', 'exec', self.ns]

    def cut(self, verb='add'):
        self._ip('route', verb, 'blackhole', f'{self.inner}/32')
        self._ip('-n', self.ns, 'route', verb, 'blackhole', f'{self.outer}/32')

    def heal(self):
        self.cut('del')

    def close(self):
        self._ip('link', 'del', self.link, check=False)
        self._ip('netns', 'del', self.ns, check=False)


def start_plc(work, name, scenario, network, domain_id):
    """The PLC simulator of a PLC row (or its reference), trusting the run's plant node."""
    from tank_launch.plc_sim import PlcSim
    host = ['--host', network.inner] if network else []
    state = work / f'{name}_plc' / 'state.json'
    state.unlink(missing_ok=True)       # a PLC of an earlier run here: not this one's tanks
    plc = PlcSim(work / f'{name}_plc', '--speed', SPEED, '--scenario', scenario,
                 '--wait-for-client', '--watchdog-s', PLC_WATCHDOG_S, '--state', state,
                 *host, env=ros_env(domain_id),
                 prefix=network.prefix() if network else ())
    plc.trust_plant(work / name / 'plant_pki')
    return plc.start()


def processes_of(node):
    """The processes a case signals: its nodes' own, or the container."""
    return node.split('+')


def nodes_of(node):
    """The nodes a case faults: a container's are all it holds."""
    return list(CONTAINED) if node == CONTAINER else node.split('+')


class Watcher:
    """The newest levels stamp of the run, seen from this process (its own ROS context)."""

    def __init__(self, domain_id):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from std_msgs.msg import Float64MultiArray

        from tank_msgs_py import contract
        from tank_msgs_py.ros_qos import topic_qos
        self.rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node('fault_matrix_watcher', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.t_s = -1.0

        def on_levels(msg):
            self.t_s = max(self.t_s, msg.data[0])
        self.node.create_subscription(Float64MultiArray, contract.LEVELS, on_levels,
                                      topic_qos(contract.LEVELS))

    def wait_until(self, t_s, timeout_s, proc):
        deadline = time.monotonic() + timeout_s
        while self.t_s < t_s and time.monotonic() < deadline and proc.poll() is None:
            self.executor.spin_once(timeout_sec=0.02)
        return self.t_s >= t_s

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


def ros_env(domain_id):
    from ros2_lite.api.ament import ros_environment
    return ros_environment(domain_id)


def open_node(out, name, timeout_s=60.0):
    """A handle on node ``name`` of the run in ``out`` (a pidfd checked against its start
    time: a PID read from the file may be another process's by now)."""
    from tank_launch.children import open_child
    return open_child(out / 'processes.json', name, timeout_s)


def run_case(node, fault, work, domain_id):
    """Run one case (fault None: the reference); return its output directory and timings."""
    from tank_launch.processes import ManagedProcess
    name = f'{node}_{fault}' if fault else f'reference_{reference_of(node)}'
    out = work / name
    work.mkdir(parents=True, exist_ok=True)
    scenario = work / 'fault_plug.yaml'
    scenario.write_text(SCENARIO)
    cmd = [sys.executable, str(SCRIPTS / 'run_system.py'), '--structure', structure_of(node),
           '--scenario', str(scenario), '--duration', str(duration_of(node)), '--realtime',
           '--speed', str(SPEED), '--out', str(out), '--record', str(out / 'bag'),
           '--no-plot', '--domain-id', str(domain_id)] + (
               ['--compose'] if node == CONTAINER and fault else [])
    # A status file of an earlier run here names processes that are gone.
    (out / 'processes.json').unlink(missing_ok=True)
    timing = {}
    environ = ros_env(domain_id)
    network = plc = None
    if node == PLC:
        from tank_launch.plc_sim import OPERATOR_ENV
        network = PlcNetwork(domain_id) if fault == 'cut' else None
        plc = start_plc(work, name, scenario, network, domain_id)
        cmd += ['--plant', plc.endpoint, '--plant-pki', str(out / 'plant_pki')]
        environ.update(OPERATOR_ENV)
    watcher = Watcher(domain_id)
    proc = ManagedProcess(name, cmd, environ, work / f'{name}.console.txt')
    handles = []
    try:
        proc.start()
        if fault and node == PLC:
            plc_fault(fault, plc, network, watcher, proc, timing, name)
        elif fault:
            handles = [open_node(out, n) for n in processes_of(node)]
            if not watcher.wait_until(FAULT_T_MIN * 60.0, 120.0, proc):
                raise RuntimeError(f'{name}: the run did not reach {FAULT_T_MIN:g} min')
            timing['fault_t_s'] = watcher.t_s
            # CLOCK_MONOTONIC is one clock for every process of the machine: run_system's
            # detection times (faults[].detected_monotonic_s) compare with it.
            timing['fault_monotonic_s'] = time.monotonic()
            sent = [h.send_signal(signal.SIGKILL if fault == 'kill' else signal.SIGSTOP)
                    for h in handles]
            if not all(sent):
                raise RuntimeError(f'{name}: a node had exited before the fault: {handles}')
            if fault == 'stop':
                try:
                    # Hung for STOP_SAMPLES samples of wall time (the plant's own samples
                    # stop too when the plant is the one hung).
                    end = time.monotonic() + STOP_SAMPLES * DT_S / SPEED
                    while time.monotonic() < end:
                        watcher.executor.spin_once(timeout_sec=0.01)
                finally:
                    for handle in handles:
                        handle.send_signal(signal.SIGCONT)
        code = proc.wait(duration_of(node) * 60.0 / SPEED + 180.0)
    finally:
        for handle in handles:
            handle.close()
        watcher.close()
        proc.stop()
        if plc is not None:
            plc.stop()
        if network is not None:
            network.close()
    if code != 0:
        raise RuntimeError(f'{name}: run_system exited with {code}:\n{proc.output()[-3000:]}')
    return out, timing


def plc_fault(fault, plc, network, watcher, proc, timing, name):
    """At FAULT_T_MIN: kill the PLC and restart it STOP_SAMPLES samples later (from its
    state file), hang it as long, or cut its network for CUT_SAMPLES samples."""
    if not watcher.wait_until(FAULT_T_MIN * 60.0, 120.0, proc):
        raise RuntimeError(f'{name}: the run did not reach {FAULT_T_MIN:g} min')
    timing['fault_t_s'] = watcher.t_s
    timing['fault_monotonic_s'] = time.monotonic()
    samples = CUT_SAMPLES if fault == 'cut' else STOP_SAMPLES
    if fault == 'kill':
        plc.process.send_signal(signal.SIGKILL)
    elif fault == 'stop':
        plc.process.send_signal(signal.SIGSTOP)
    else:
        network.cut()
    try:
        end = time.monotonic() + samples * DT_S / SPEED
        while time.monotonic() < end:
            watcher.executor.spin_once(timeout_sec=0.01)
    finally:
        if fault == 'kill':
            plc.start()
        elif fault == 'stop':
            plc.process.send_signal(signal.SIGCONT)
        else:
            network.heal()


def bag_messages(bag, topic):
    """The data of every message on ``topic`` in the bag, in the order recorded."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import get_typestore, Stores
    with AnyReader([Path(bag)], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        connections = [c for c in reader.connections if c.topic == topic]
        for connection, _t, raw in reader.messages(connections=connections):
            yield reader.deserialize(raw, connection.msgtype).data


def bag_levels_samples(bag):
    from tank_msgs_py import contract
    return {round(data[0] / DT_S) for data in bag_messages(bag, contract.LEVELS)}


def bag_structures(bag, n_tanks=3):
    """{sample: structure} of the conditions in the bag."""
    from tank_msgs_py import codec, contract
    from tank_plant.model import LineParams
    limits = codec.LineLimits.of(LineParams(n_tanks=n_tanks))
    out = {}
    for data in bag_messages(bag, contract.CONDITIONS):
        t_s, conditions = codec.unpack_conditions(data, limits)
        out[round(t_s / DT_S)] = str(conditions.structure)
    return out


def by_sample(record, steps):
    """(levels, flows, present) per sample index 0..steps-1: the rows of samples a PLC's
    clock passed while its link was down are not in the record, NaN here."""
    levels = np.full((steps, record.n_tanks), np.nan)
    flows = np.full((steps, record.n_tanks + 1), np.nan)
    for t_min, h, q in zip(record.t_min, record.levels, record.flows):
        k = int(round(t_min * 60.0 / DT_S))
        if k < steps:
            levels[k], flows[k] = h, q
    return levels, flows, ~np.isnan(levels[:, 0])


def flow_moves(flows):
    """Per sample, the largest flow move from the sample before it that the line had (the
    two ends of a gap are neighbours); 0 where there is none."""
    moves = np.zeros(len(flows))
    previous = None
    for k, row in enumerate(flows):
        if np.isnan(row[0]):
            continue
        if previous is not None:
            moves[k] = np.abs(row - previous).max()
        previous = row
    return moves


def measure(node, fault, out, timing, reference):
    """The matrix row of one case, from its outputs and the reference run's."""
    from tank_sim.record import RunRecord
    metrics = json.loads((out / 'metrics.json').read_text())[structure_of(node)]
    record = RunRecord.read_csv(out / 'timeseries.csv')
    ref = RunRecord.read_csv(reference / 'timeseries.csv')
    steps = steps_of(node)
    levels, flows, present = by_sample(record, steps)
    ref_levels, ref_flows, _ = by_sample(ref, steps)
    fault_k = int(round(timing['fault_t_s'] / DT_S))
    # Faults seen after the injection, on the wall clock that run_system and this script
    # share (its view of the newest sample can lag this watcher's by a sample under load).
    faults = [f for f in metrics['faults'] if f['node'] in nodes_of(node)
              and f['detected_monotonic_s'] is not None
              and f['detected_monotonic_s'] >= timing['fault_monotonic_s']]
    # Each faulty node's first fault after the injection; a row takes the slowest of them.
    firsts = [next((f for f in faults if f['node'] == n), None) for n in nodes_of(node)]
    row = {'case': f'{node}:{fault}', 'node': node, 'fault': fault, 'samples': steps,
           'faults': faults, 'skipped_samples': int(steps - present.sum())}
    dt_min = DT_S / 60.0
    if all(f is not None and f['detected_t_min'] is not None for f in firsts):
        row['detection_ms'] = max(1000.0 * (f['detected_monotonic_s']
                                            - timing['fault_monotonic_s']) for f in firsts)
        # In sample periods of wall time (a sample lasts DT_S / SPEED s in real time).
        row['detected_samples'] = round(row['detection_ms'] / (1000.0 * DT_S / SPEED), 2)
    else:
        row['detected_samples'] = None
        row['detection_ms'] = None
    row['stale_setpoint_samples'] = metrics['stale_setpoint_samples']
    row['max_level_dev_vs_fault_free_m'] = float(np.nanmax(np.abs(levels - ref_levels)))
    recovered = None
    if all(f is not None and f['recovered_t_min'] is not None for f in firsts):
        recovered = max(f['recovered_t_min'] for f in firsts)
    if recovered is not None:
        k = int(round(recovered / dt_min))
        # The first sample the line had from then on: against a PLC whose clock ran on
        # while the link was down, the samples after the loss are a gap.
        k = min(k + int(np.argmax(present[k:])), steps - 1) if k < steps else k
        window = slice(max(k - 1, 1), min(k + RESUME_WINDOW, steps))
        row['resume_flow_jump_kg_min'] = float(flow_moves(flows)[window].max(initial=0.0))
        row['resume_flow_jump_fault_free_kg_min'] = float(
            flow_moves(ref_flows)[window].max(initial=0.0))
        row['recovered_samples'] = k - fault_k
    else:
        row['resume_flow_jump_kg_min'] = None
        row['resume_flow_jump_fault_free_kg_min'] = None
        row['recovered_samples'] = None
    # Of the samples the line had (a PLC's skipped ones it never had).
    recorded = bag_levels_samples(out / 'bag')
    row['bag_missing_samples'] = len([k for k in range(steps)
                                      if present[k] and k not in recorded])
    if structure_of(node) == 'mpc':
        # The supervisor's fallback: samples from the fault to the first conditions of
        # another structure, and whether the line ever went back to the MPC after it.
        structures = bag_structures(out / 'bag')
        switched = min((k for k, s in structures.items() if k >= fault_k and s != 'mpc'),
                       default=None)
        row['fallback_samples'] = None if switched is None else switched - fault_k
        row['fallback_structure'] = None if switched is None else structures[switched]
        row['back_to_mpc'] = switched is not None and any(
            s == 'mpc' for k, s in structures.items() if k > switched)
    row['tpm_response_min'] = metrics['tpm_response_min']
    row['final_flows_kg_min'] = [float(q) for q in record.flows[-1]]
    row['overflow_events'] = metrics['overflow_events']
    return row


def markdown(rows, load):
    def cell(x, fmt='{:g}'):
        return '-' if x is None else fmt.format(x)
    lines = [
        '# Reliability: the fault matrix',
        '',
        'Generated by `scripts/fault_matrix.py` (do not edit). Each row is one real-time run',
        f'(x{SPEED:g}, {DT_S:g} s samples, {DURATION_MIN:g} simulated min, recorded to a bag):',
        f'at {FAULT_T_MIN:g} min the node is killed (SIGKILL; run_system respawns it) or hung',
        f'(SIGSTOP for {STOP_SAMPLES} samples of wall time, then SIGCONT); a q3 plug follows at',
        f'{PLUG_T_MIN:g} min; the pair rows fault two nodes at once, and the `{CONTAINER}` rows',
        'the container of `run_system.py --compose` (every node but the plant in one process:',
        'its death or hang is each of its nodes\'). The MPC rows run structure `mpc` (the',
        'supervisor falls back to `src_tracking`), the others `src_tracking`; each is compared',
        'with a fault-free run of the same structure (processes of their own).',
        '',
        f'The `{PLC}` rows run the line against the PLC simulator over OPC UA',
        '(`run_system.py --plant`, docs/plant_io.md), compared with a fault-free run against',
        f'it: the PLC killed and restarted {STOP_SAMPLES} samples later from its state file',
        f'(`kill`), hung for {STOP_SAMPLES} samples (`stop`), or its network cut for',
        f'{CUT_SAMPLES} samples (`cut`: a network namespace, every packet between it and the',
        f'line dropped). Its watchdog is {PLC_WATCHDOG_S:g} s (3 samples): a hang or a cut',
        'outlasts it and engages its safe state (every valve closed) until the line writes',
        'again; the line\'s first sample after it waits for the PLC to deliver the rewritten',
        'setpoints (docs/plant_io.md). The PLC\'s clock runs free, so the plug acts inside a',
        'sample period and the TPM\'s first move varies: these rows run',
        f'{PLC_DURATION_MIN:g} simulated min, for the line to settle at the plug\'s capacity.',
        '',
        '* **detected**: wall time from the fault to the health\'s first report of the node,',
        f'  in sample periods ({1000.0 * DT_S / SPEED:.0f} ms each) and in ms (heartbeat 0.05 s,',
        '  stale after 0.2 s; or two samples unanswered);',
        '* **stale q0..qN**: samples integrated without a fresh setpoint for each flow;',
        '* **max |h - h_ref|**: largest level difference from the fault-free run [m];',
        '* **resume jump**: largest flow move in the samples around the node\'s return, and the',
        '  fault-free run\'s in the same samples [kg/min];',
        '* **bag gaps**: samples of the line whose levels are missing from the bag;',
        '* **skipped**: samples missing from timeseries.csv; against a PLC, those its clock',
        '  passed while the link was down (the line never had them; 0 where the plant is the',
        '  model);',
        '* **recovered after**: samples from the fault to the first sample after the node was',
        '  seen healthy again (against a PLC, on its clock: across the skipped samples).',
        '',
        f'Machine: {load}.',
        '',
        '| case | detected (samples / ms) | recovered after (samples) | stale q0..qN | '
        'max \\|h - h_ref\\| [m] | resume jump [kg/min] (fault-free) | bag gaps | '
        'skipped | final flows [kg/min] |',
        '|---|---|---|---|---|---|---|---|---|',
    ]
    for r in rows:
        lines.append(
            f"| `{r['case']}` | {cell(r['detected_samples'], '{:.1f}')} / "
            f"{cell(r['detection_ms'], '{:.0f}')} | {cell(r['recovered_samples'])} | "
            f"{', '.join(str(x) for x in r['stale_setpoint_samples'])} | "
            f"{r['max_level_dev_vs_fault_free_m']:.4f} | "
            f"{cell(r['resume_flow_jump_kg_min'], '{:.0f}')} "
            f"({cell(r['resume_flow_jump_fault_free_kg_min'], '{:.0f}')}) | "
            f"{r['bag_missing_samples']} | {r['skipped_samples']} | "
            f"{', '.join(f'{q:.0f}' for q in r['final_flows_kg_min'])} |")
    return '\n'.join(lines) + '\n'


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--case', action='append', choices=CASES,
                        help='run only these cases (repeatable; default: all)')
    parser.add_argument('--out', type=Path, default=None, help='keep the runs here')
    parser.add_argument('--doc', type=Path, default=ROOT / 'docs' / 'reliability.md',
                        help='the table to write (only when every case ran)')
    parser.add_argument('--json', type=Path, default=None, help='also write the rows as JSON')
    args = parser.parse_args(argv)
    cases = [c.split(':') for c in (args.case or CASES)]
    if [PLC, 'cut'] in cases and os.geteuid() != 0:
        parser.error(f'{PLC}:cut needs root (a network namespace): run as root, or pick the '
                     'cases with --case')
    from ros2_lite.api.ament import join_localhost_graph
    from ros2_lite.api.domain import unique_domain_id
    join_localhost_graph()   # the watcher joins the runs' graph as their nodes do
    domain_id = unique_domain_id()
    with tempfile.TemporaryDirectory() as tmp:
        work = args.out or Path(tmp)
        references = {}
        rows = []
        for node, fault in cases:
            reference = reference_of(node)
            if reference not in references:
                references[reference], _ = run_case(node, None, work, domain_id)
            out, timing = run_case(node, fault, work, domain_id)
            row = measure(node, fault, out, timing, references[reference])
            rows.append(row)
            print(f"{row['case']:>18}: detected {row['detected_samples']} samples "
                  f"({row['detection_ms']} ms), stale {row['stale_setpoint_samples']}, "
                  f"max |h - h_ref| {row['max_level_dev_vs_fault_free_m']:.4f} m, "
                  f"bag gaps {row['bag_missing_samples']}", flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + '\n')
    if not args.case:
        load = f'{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at the end'
        args.doc.write_text(markdown(rows, load))
        print(f'wrote {args.doc}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
