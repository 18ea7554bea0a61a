"""Stopping run_system.py stops every node it started (no orphans), for Ctrl-C and SIGTERM.

Truth: the processes run_system listed in processes.json, held by pidfds (the operating
system says when each exits).
"""
import json
import signal
import subprocess

import pytest

from system_helpers import LevelsWatcher, start_system
from tank_launch.children import open_child

pytestmark = [pytest.mark.slow, pytest.mark.realtime]

DEADLINE_S = 60.0


@pytest.mark.parametrize('signum', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_a_stopped_run_stops_its_nodes(tmp_path, signum):
    proc, out, console = start_system(tmp_path, 'src_tracking', 60)
    console.close()   # the child holds its own copy
    nodes = []
    watcher = LevelsWatcher()
    try:
        # Samples flow once every node matched its peers (run_system's start gate): the
        # line is up, every node is listed.
        assert watcher.wait_until(3 * 10.0, DEADLINE_S, proc), \
            (tmp_path / 'console.txt').read_text()
        # Held by pidfds: a node that exits counts as stopped, reaped or not, and no other
        # process is looked at or hit if its PID is reused.
        nodes += [open_child(out / 'processes.json', name, DEADLINE_S)
                  for name in json.loads((out / 'processes.json').read_text())]
        proc.send_signal(signum)
        code = proc.wait(timeout=DEADLINE_S)
    finally:
        watcher.close()
        if proc.poll() is None:         # let it stop its nodes first, then make sure
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=DEADLINE_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        left = [node.name for node in nodes if node.alive()]
        for node in nodes:
            node.send_signal(signal.SIGKILL)   # a no-op on one that stopped
            node.close()
    console = (tmp_path / 'console.txt').read_text()
    assert code == 130, f'exit {code}:\n{console}'
    assert 'Traceback' not in console, console
    assert not left, f'nodes left running after {signal.Signals(signum).name}: {left}'
