"""Faults in real time: a node killed while the line runs (issue: the line keeps control).

Each case starts the whole system with scripts/run_system.py in real time (x60, a 10 s sample
every 1/6 s), kills one node with SIGKILL by the PID that DIR/processes.json gives, and
checks on data: the exit status, processes.json, metrics.json (faults, samples without a
fresh setpoint per flow), the time series (every sample, the plug after the fault handled)
and, for the MPC, the structure in the conditions stream.
"""
import json
import signal
import subprocess
import sys

import numpy as np
import pytest
from std_msgs.msg import Float64MultiArray

from ros2_lite.api.domain import unique_domain_id
from system_helpers import assert_records_equal, env, LevelsWatcher, read_record, SCRIPTS
from tank_msgs_py import codec, contract
from tank_msgs_py.contract import Structure
from tank_msgs_py.ros_qos import topic_qos
from tank_plant.model import LineParams

pytestmark = [pytest.mark.slow, pytest.mark.realtime]

DT_S = 10.0
SPEED = 60.0
LIMITS = codec.LineLimits.of(LineParams())


def start_system(tmp_path, structure, duration_min, *extra, speed=SPEED):
    out = tmp_path / 'run'
    console = open(tmp_path / 'console.txt', 'w')
    proc = subprocess.Popen(
        [sys.executable, str(SCRIPTS / 'run_system.py'), '--structure', structure,
         '--scenario', 'q3_plug', '--duration', str(duration_min), '--realtime', '--speed',
         str(speed), '--out', str(out), '--no-plot', '--domain-id', str(unique_domain_id()),
         *extra], env=env(), stdout=console, stderr=subprocess.STDOUT)
    return proc, out, console


def signal_node(out, name, sig, timeout_s=60.0):
    """Send ``sig`` to node ``name`` of the run in ``out`` (by a pidfd checked against its
    start time, never a remembered PID); return the PID it had."""
    from tank_launch.children import open_child
    with open_child(out / 'processes.json', name, timeout_s) as node:
        assert node.send_signal(sig), f'{name} had exited before {signal.Signals(sig).name}'
        return node.pid


def finish(proc, console, tmp_path, timeout_s):
    try:
        code = proc.wait(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=30)
        console.close()
    return code, (tmp_path / 'console.txt').read_text()


def test_killed_station_is_respawned_and_its_neighbours_never_stall(tmp_path):
    watcher = LevelsWatcher()
    proc, out, console = start_system(tmp_path, 'src_tracking', 12)
    try:
        assert watcher.wait_until(120.0, timeout_s=90, proc=proc), 'no levels from the system'
        kill_t_s = max(watcher.stamps)
        pid = signal_node(out, 'src_tank_2', signal.SIGKILL)
        code, console_text = finish(proc, console, tmp_path, timeout_s=180)
    finally:
        watcher.close()
    assert code == 0, f'run_system did not survive the kill ({code}):\n{console_text}'
    processes = json.loads((out / 'processes.json').read_text())
    assert processes['src_tank_2']['restarts'] == 1 and processes['src_tank_2']['pid'] != pid
    assert all(p['restarts'] == 0 for name, p in processes.items() if name != 'src_tank_2')

    metrics = json.loads((out / 'metrics.json').read_text())['src_tracking']
    faults = [f for f in metrics['faults'] if f['node'] == 'src_tank_2' and f['exited']]
    assert len(faults) == 1, metrics['faults']
    fault = faults[0]
    dt_min = DT_S / 60.0
    assert fault['lost_t_min'] >= kill_t_s / 60.0 - 1e-9
    assert fault['detected_t_min'] - fault['lost_t_min'] <= 2 * dt_min + 1e-9, fault
    assert fault['recovered_t_min'] is not None, 'station 2 never came back'
    stale = metrics['stale_setpoint_samples']
    # Station 2 owns q2: its outage shows there; its neighbours kept answering.
    assert stale[2] >= 2, stale
    assert stale[0] < stale[2] and stale[1] < stale[2] and stale[3] < stale[2], stale

    record = read_record(out / 'timeseries.csv')
    assert len(record) == 72, 'a sample is missing from the time series'
    flows = np.array(record.flows)
    # The q3 plug (10 min) came after the fault and is handled: the TPM (q0) is at the
    # plug's capacity at the plug sample (src_tracking moves it at once), no tank overflows
    # and the levels stay near their setpoints.
    plug = int(round(10.0 / dt_min))
    assert flows[plug, 0] <= 3500.0 + 1.0, f'q0 {flows[plug, 0]} did not move to the plug'
    assert not metrics['overflow_events'], metrics['overflow_events']
    assert max(metrics['max_abs_level_dev_m']) < 0.5, metrics['max_abs_level_dev_m']


def test_killed_mpc_falls_back_within_two_samples_and_stays(tmp_path):
    watcher = LevelsWatcher()
    codes = {}

    def on_conditions(msg):
        t_s, c = codec.unpack_conditions(msg.data, LIMITS)
        codes[t_s] = c.structure
    watcher.node.create_subscription(Float64MultiArray, contract.CONDITIONS, on_conditions,
                                     topic_qos(contract.CONDITIONS))
    proc, out, console = start_system(tmp_path, 'mpc', 6)
    try:
        assert watcher.wait_until(60.0, timeout_s=120, proc=proc), 'no levels from the system'
        kill_t_s = max(watcher.stamps)
        signal_node(out, 'mpc', signal.SIGKILL)
        assert watcher.wait_until(300.0, timeout_s=120, proc=proc)
        code, console_text = finish(proc, console, tmp_path, timeout_s=180)
    finally:
        watcher.close()
    assert code == 0, console_text
    assert all(s == Structure.MPC for t, s in codes.items() if t <= kill_t_s)
    switched = min(t for t, s in codes.items() if s != Structure.MPC)
    assert codes[switched] == contract.DEFAULT_FALLBACK
    # Lost at the first sample after the kill; the fallback's conditions at most 2 later.
    assert switched - kill_t_s <= 3 * DT_S + 1e-6, (kill_t_s, switched)
    assert all(s == contract.DEFAULT_FALLBACK for t, s in codes.items() if t >= switched), \
        'the line went back to the MPC without a command'


@pytest.mark.parametrize('node, structure', [
    ('src_tank_2', 'src_bias'), ('plant', 'src_bias'), ('supervisor', 'src_bias'),
    ('mpc', 'mpc')])
def test_lockstep_node_killed_is_respawned_and_the_run_equals_the_fault_free_one(
        tmp_path, node, structure):
    """Lockstep stays deterministic: the node continues from its checkpoint at the sample
    it stopped at, and the record equals the in-process simulation (no fault) to 1e-9.

    src_bias keeps an integrator (unlike src_tracking, which re-tracks the applied flows),
    so a station that lost its state would show here; the MPC resumes with its warm start.
    """
    watcher = LevelsWatcher()
    out = tmp_path / 'run'
    console = open(tmp_path / 'console.txt', 'w')
    args = ['--structure', structure, '--scenario', 'q3_plug', '--duration', '60',
            '--no-plot']
    proc = subprocess.Popen(
        [sys.executable, str(SCRIPTS / 'run_system.py'), *args, '--out', str(out),
         '--lockstep-timeout', '30', '--domain-id', str(unique_domain_id())],
        env=env(), stdout=console, stderr=subprocess.STDOUT)
    try:
        assert watcher.wait_until(20 * 60.0, timeout_s=120, proc=proc), 'no levels'
        signal_node(out, node, signal.SIGKILL)
        code, console_text = finish(proc, console, tmp_path, timeout_s=300)
    finally:
        watcher.close()
    assert code == 0, console_text
    processes = json.loads((out / 'processes.json').read_text())
    assert processes[node]['restarts'] == 1, f'{node} was not killed mid-run:\n{console_text}'
    reference = tmp_path / 'sim'
    subprocess.run([sys.executable, str(SCRIPTS / 'simulate.py'), *args, '--out',
                    str(reference)], env=env(), check=True, capture_output=True)
    assert_records_equal(read_record(out / 'timeseries.csv'),
                         read_record(reference / 'timeseries.csv'), atol=1e-9,
                         what=f'{node} killed in lockstep')
