"""Recording runs as rosbag2 bags and analysing them from the bag alone.

Truth: the run's own record (what run_system.py received live) and an independent reader of
the bag (rosbags' AnyReader); the bag's metadata against the fields real rosbag2 writes.
"""
import json
import subprocess
import sys

import pytest
import yaml
from ros2_lite.api.domain import unique_domain_id
from rosbags.highlevel import AnyReader

from system_helpers import env, LevelsWatcher, read_record, run_script, SCRIPTS
from tank_msgs_py import contract

pytestmark = [pytest.mark.slow, pytest.mark.realtime]

#: The q1 plug at 10 min moves src_bias's TPM 5 min later: every metric has something to say.
DURATION_MIN = 20
STEPS = DURATION_MIN * 6
DT_S = 10.0


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_lockstep_bag_has_every_sample_and_analyses_to_the_same_metrics(tmp_path, storage):
    bag = tmp_path / 'bag'
    run_script('run_system.py', '--structure', 'src_bias', '--scenario', 'q1_plug',
               '--duration', DURATION_MIN, '--out', tmp_path / 'run', '--record', bag,
               '--storage', storage, '--no-plot')
    with AnyReader([bag]) as reader:
        counts = {}
        for connection, _t, raw in reader.messages():
            counts[connection.topic] = counts.get(connection.topic, 0) + 1
            if connection.topic == contract.LEVELS:
                reader.deserialize(raw, connection.msgtype)  # decodes with its own types
    # Levels at t_0 .. t_K: one per sample and the final state.
    assert counts[contract.LEVELS] == STEPS + 1
    assert counts[contract.APPLIED_FLOWS] == STEPS + 1
    assert counts[contract.CONDITIONS] == STEPS + 1
    metadata = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert metadata['storage_identifier'] == storage
    assert metadata['version'] >= 5 and metadata['message_count'] == sum(counts.values())
    assert {'duration', 'starting_time', 'relative_file_paths', 'files'} <= set(metadata)
    topics = {t['topic_metadata']['name']: t for t in metadata['topics_with_message_count']}
    levels = topics[contract.LEVELS]
    assert levels['message_count'] == STEPS + 1
    assert levels['topic_metadata']['type'] == 'std_msgs/msg/Float64MultiArray'
    assert levels['topic_metadata']['serialization_format'] == 'cdr'
    assert 'transient_local' in str(levels['topic_metadata']['offered_qos_profiles']).lower()

    run_script('analyze_bag.py', bag, '--out', tmp_path / 'analysis', '--no-plot')
    live = json.loads((tmp_path / 'run' / 'metrics.json').read_text())['src_bias']
    assert live['tpm_response_min'] is not None and live['throughput_loss_kg'] > 0.0, live
    from_bag = json.loads((tmp_path / 'analysis' / 'metrics.json').read_text())['src_bias']
    for key, value in live.items():
        # The bag knows its directory, not the scenario's name; faults and stale setpoints
        # are what the start script saw of its processes and heard from the plant's
        # heartbeat (stale and conflicting setpoints), which the bag does not hold.
        if key in ('scenario', 'faults', 'stale_setpoint_samples',
                   'conflicting_setpoint_samples'):
            continue
        assert from_bag[key] == pytest.approx(value, abs=1e-9), key
    assert (tmp_path / 'analysis' / 'timeseries.csv').read_text() == \
        (tmp_path / 'run' / 'timeseries.csv').read_text()


def test_plug_from_ros2_topic_pub_shows_in_bag_and_plot(tmp_path):
    """The README's interactive workflow: real time, a plug with `ros2 topic pub --once`."""
    bag = tmp_path / 'bag'
    console = tmp_path / 'console.txt'
    with open(console, 'w') as sink:
        system = subprocess.Popen(
            [sys.executable, str(SCRIPTS / 'run_system.py'), '--structure', 'src_tracking',
             '--scenario', 'throughput_up', '--duration', '10', '--realtime', '--speed', '60',
             '--out', str(tmp_path / 'run'), '--record', str(bag),
             '--domain-id', str(unique_domain_id())],
            env=env(), stdout=sink, stderr=subprocess.STDOUT)
    ros2 = str(SCRIPTS.parent / '.venv' / 'bin' / 'ros2')
    watcher = LevelsWatcher()
    published_after_s = 60.0
    try:
        # Publish during the run: after 60 s of simulated time.
        assert watcher.wait_until(published_after_s, timeout_s=60, proc=system), \
            console.read_text()
        pub = subprocess.run(
            [ros2, 'topic', 'pub', '--once', '-w', '2', '--max-wait-time-secs', '20',
             contract.CMD_FLOW_MAX,
             'std_msgs/msg/Float64MultiArray', '{data: [2, 2500]}'],
            env=env(), capture_output=True, text=True, timeout=60)
        assert pub.returncode == 0, pub.stderr
        assert 'publishing #1' in pub.stdout
        assert system.wait(timeout=120) == 0, console.read_text()
    finally:
        watcher.close()
        if system.poll() is None:
            system.terminate()
            system.wait(timeout=30)
    run_script('analyze_bag.py', bag, '--out', tmp_path / 'analysis')
    record = read_record(tmp_path / 'analysis' / 'timeseries.csv')
    # From the bag alone: q2's maximum changed once, to the plug, after it was published.
    q2_max = [row[2] for row in record.flow_maxima]
    changes = [k for k in range(1, len(record)) if q2_max[k] != q2_max[k - 1]]
    assert len(changes) == 1, f'q2 maximum changed at samples {changes}: {q2_max}'
    k = changes[0]
    assert (q2_max[k - 1], q2_max[k]) == (9000.0, 2500.0), q2_max
    assert k * DT_S > published_after_s, f'plug in force at t = {k * DT_S} s, before it was sent'
    assert all(row[2] <= 2500.0 for row in record.flows[k:])
    assert (tmp_path / 'analysis' / 'plot.png').stat().st_size > 10_000
