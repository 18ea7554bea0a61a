"""Faults in lockstep: a node killed mid-run continues from its checkpoint, exactly.

Each case starts the whole system with scripts/run_system.py in lockstep, kills one node with
SIGKILL (by a pidfd on the process DIR/processes.json names) and checks that the respawned
node continued where it stopped: the record equals the in-process simulation of the
fault-free run to 1e-9. The real-time faults (every node kind killed or hung, its loss
detected, its neighbours never stalled, the MPC's fallback) are the rows of the fault
matrix, tests/test_fault_matrix.py.
"""
import json
import signal
import subprocess
import sys

import pytest

from ros2_lite.api.domain import unique_domain_id
from system_helpers import (assert_records_equal, env, finish, LevelsWatcher, read_record,
                            SCRIPTS, signal_node)

pytestmark = pytest.mark.slow


@pytest.mark.parametrize('node, structure', [
    ('src_tank_2', 'src_bias'), ('plant', 'src_bias'), ('supervisor', 'src_bias'),
    ('mpc', 'mpc')])
def test_lockstep_node_killed_is_respawned_and_the_run_equals_the_fault_free_one(
        tmp_path, node, structure):
    """Lockstep stays deterministic: the node continues from its checkpoint at the sample
    it stopped at, and the record equals the in-process simulation (no fault) to 1e-9.

    src_bias keeps an integrator (unlike src_tracking, which re-tracks the applied flows),
    so a station that lost its state would show here; the MPC resumes with its warm start.
    The kill comes at 12 min, mid-transient: 2 min after the q3 plug, with the integrators
    far from where they started.
    """
    watcher = LevelsWatcher()
    out = tmp_path / 'run'
    console = open(tmp_path / 'console.txt', 'w')
    args = ['--structure', structure, '--scenario', 'q3_plug', '--duration', '30',
            '--no-plot']
    proc = subprocess.Popen(
        [sys.executable, str(SCRIPTS / 'run_system.py'), *args, '--out', str(out),
         '--lockstep-timeout', '30', '--domain-id', str(unique_domain_id())],
        env=env(), stdout=console, stderr=subprocess.STDOUT)
    try:
        assert watcher.wait_until(12 * 60.0, timeout_s=120, proc=proc), 'no levels'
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
