"""Real-time mode: a plug published on the command topic during a run takes effect at the
next sample (the supervisor puts it in the conditions of the first sample after it, and the
plant applies those conditions to that very sample).

Which sample the supervisor had when the command came is data on its command log
(contract.COMMAND_LOG: the verdict and the last sample it had); when the plug took effect is
data too: the run's record (the flow maxima the plant applied). Pacing to the wall clock is
measured by scripts/bench_system.py (speed is for benchmarks, not tests).
"""
import json
import subprocess
import sys
import time

from std_msgs.msg import Float64MultiArray

from ros2_lite.api.domain import unique_domain_id
from system_helpers import env, LevelsWatcher, read_record, SCRIPTS
from tank_msgs_py import contract
from tank_msgs_py.ros_qos import topic_qos
import pytest

pytestmark = [pytest.mark.slow, pytest.mark.realtime]

DT_S = 10.0


def test_plug_published_while_running_applies_at_the_next_sample(tmp_path):
    watcher = LevelsWatcher(topics=(contract.COMMAND_LOG,))
    plug = watcher.node.create_publisher(Float64MultiArray, contract.CMD_FLOW_MAX,
                                         topic_qos(contract.CMD_FLOW_MAX))
    out = tmp_path / 'run'
    with open(tmp_path / 'console.txt', 'w') as console:
        proc = subprocess.Popen(
            [sys.executable, str(SCRIPTS / 'run_system.py'), '--structure', 'src_tracking',
             '--scenario', 'q3_plug', '--duration', '4', '--realtime', '--speed', '60',
             '--out', str(out), '--no-plot', '--domain-id', str(unique_domain_id())],
            env=env(), stdout=console, stderr=subprocess.STDOUT)
    try:
        # Publish once, after the run has passed 60 s of simulated time.
        assert watcher.wait_until(60.0, timeout_s=60, proc=proc), 'no levels from the system'
        deadline = time.monotonic() + 30
        while plug.get_subscription_count() == 0 and time.monotonic() < deadline:
            watcher.executor.spin_once(timeout_sec=0.02)
        plug.publish(Float64MultiArray(data=[1.0, 3000.0]))
        log = watcher.received[contract.COMMAND_LOG]
        assert watcher.spin_until(lambda: log, timeout_s=60), 'no verdict on the command log'
        assert proc.wait(timeout=120) == 0, (tmp_path / 'console.txt').read_text()
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=30)
        watcher.close()
    verdicts = [json.loads(text) for text in log]
    assert len(verdicts) == 1, verdicts
    accepted = verdicts[0]
    assert (accepted['topic'], accepted['accepted']) == (contract.CMD_FLOW_MAX, True), accepted
    assert accepted['text'].startswith('q1 maximum 3000 kg/min'), accepted
    record = read_record(out / 'timeseries.csv')
    q1_max = [row[1] for row in record.flow_maxima]
    changes = [k for k in range(1, len(record)) if q1_max[k] != q1_max[k - 1]]
    assert len(changes) == 1, f'q1 maximum changed at samples {changes}: {q1_max}'
    k = changes[0]
    assert (q1_max[k - 1], q1_max[k]) == (9000.0, 3000.0), q1_max
    assert k * DT_S == accepted['last_t_s'] + DT_S, (
        f'plug in force from t = {k * DT_S:g} s: not the sample after the one the supervisor '
        f'had when it accepted the command ({accepted})')
    assert all(row[1] <= 3000.0 for row in record.flows[k:]), 'plant did not apply the plug'
    assert record.flows[k - 1][1] > 3000.0, 'q1 was above the new maximum before the plug'
