"""Stopping run_system.py stops every node it started (no orphans), for Ctrl-C and SIGTERM.

Truth: the PIDs run_system listed in processes.json, checked with the operating system.
"""
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from system_helpers import env, SCRIPTS
from ros2_lite.api.processes import wait_for_pid

DEADLINE_S = 60.0


def alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie (exited, not yet reaped by a parent that is gone) counts as stopped; a process
    # reaped between the two looks has no /proc entry left.
    try:
        with open(f'/proc/{pid}/stat') as stat:
            return stat.read().split(')')[-1].split()[0] != 'Z'
    except OSError:
        return False


@pytest.mark.parametrize('signum', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_a_stopped_run_stops_its_nodes(tmp_path, signum):
    out = tmp_path / 'run'
    with open(tmp_path / 'console.txt', 'w') as sink:
        proc = subprocess.Popen(
            [sys.executable, str(SCRIPTS / 'run_system.py'), '--structure', 'src_tracking',
             '--scenario', 'q3_plug', '--realtime', '--speed', '60', '--duration', '60',
             '--out', str(out), '--no-plot'],
            env=env(), stdout=sink, stderr=subprocess.STDOUT)
    try:
        wait_for_pid(out / 'processes.json', 'src_tank_3', DEADLINE_S)
        deadline = time.monotonic() + DEADLINE_S
        while 'matched after' not in (tmp_path / 'console.txt').read_text():
            assert proc.poll() is None and time.monotonic() < deadline, \
                (tmp_path / 'console.txt').read_text()
            time.sleep(0.05)   # another process writes the file: poll it
        pids = {name: entry['pid'] for name, entry in
                json.loads((out / 'processes.json').read_text()).items()}
        proc.send_signal(signum)
        code = proc.wait(timeout=DEADLINE_S)
    finally:
        if proc.poll() is None:         # let it stop its nodes first, then make sure
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=DEADLINE_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    console = (tmp_path / 'console.txt').read_text()
    assert code == 130, f'exit {code}:\n{console}'
    assert 'Traceback' not in console, console
    left = {name: pid for name, pid in pids.items() if alive(pid)}
    for pid in left.values():
        os.kill(pid, signal.SIGKILL)
    assert not left, f'nodes left running after {signal.Signals(signum).name}: {left}'
