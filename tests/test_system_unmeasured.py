"""An unmeasured plug is known to the plant alone, over DDS.

One lockstep run per kind of controller (`src_tracking` stations; the MPC, beside the
stations that stand by as its fallback) on q3_plug with ``--unmeasured``, brought up held so that
the graph can be read before the first sample, recorded to a bag. Truth: the ROS graph (who
subscribes to what) and the bag, read with an independent reader (rosbags):

* no controller (station, MPC) subscribes to a truth topic (``contract.TRUTH_TOPICS``); the
  plant subscribes to the disturbances;
* the conditions the controllers read never carry the plug, while the plant-only
  disturbances carry it from the plug's sample on;
* the plant applied the plug, and the TPM moved to (below) its capacity.
"""
import subprocess
import sys
import time

from numpy.testing import assert_allclose
import pytest
from rosbags.highlevel import AnyReader

from system_helpers import env, LevelsWatcher, read_record, SCRIPTS
from ros2_lite.api.domain import unique_domain_id
from tank_msgs_py import codec, contract
from tank_plant.model import LineParams

pytestmark = pytest.mark.slow

DURATION_MIN = 30
PLUG_T_S, PLUG_KG_MIN = 600.0, 3500.0   # q3_plug.yaml: q3 maximum 4500 -> 3500 at 10 min
LIMITS = codec.LineLimits.of(LineParams())
DEADLINE_S = 120.0
STATIONS = ('src_tank_1', 'src_tank_2', 'src_tank_3')
#: The controllers of each structure (the MPC's line starts the stations too, as fallback).
CONTROLLERS = {'src_tracking': STATIONS, 'mpc': STATIONS + ('mpc',)}


def subscribers(node, topic):
    return {info.node_name for info in node.get_subscriptions_info_by_topic(topic)}


@pytest.mark.parametrize('structure', sorted(CONTROLLERS))
def test_unmeasured_plug_reaches_the_plant_only(tmp_path, structure):
    from std_msgs.msg import Empty
    from tank_msgs_py.ros_qos import topic_qos

    out, bag = tmp_path / 'run', tmp_path / 'bag'
    watcher = LevelsWatcher()
    node = watcher.node
    start = node.create_publisher(Empty, contract.CMD_START, topic_qos(contract.CMD_START))
    with open(tmp_path / 'run_system.out', 'w') as sink:
        proc = subprocess.Popen(
            [sys.executable, str(SCRIPTS / 'run_system.py'), '--structure', structure,
             '--scenario', 'q3_plug', '--unmeasured', '--duration', str(DURATION_MIN),
             '--record', str(bag), '--out', str(out), '--no-plot', '--hold',
             '--domain-id', str(unique_domain_id())],
            env=env(), stdout=sink, stderr=subprocess.STDOUT)
    try:
        # Held: every node is up and matched; wait until this process sees their endpoints.
        deadline = time.monotonic() + DEADLINE_S
        controllers = set(CONTROLLERS[structure])
        expected = {contract.DISTURBANCES: {'plant'}, contract.LEVELS: controllers}
        while any(not want <= subscribers(node, topic) for topic, want in expected.items()):
            assert proc.poll() is None, (tmp_path / 'run_system.out').read_text()
            assert time.monotonic() < deadline, {t: subscribers(node, t) for t in expected}
            watcher.executor.spin_once(timeout_sec=0.05)
        truth_readers = {topic: subscribers(node, topic) for topic in contract.TRUTH_TOPICS}
        while start.get_subscription_count() == 0:
            assert time.monotonic() < deadline, 'the plant never matched the start command'
            watcher.executor.spin_once(timeout_sec=0.05)
        start.publish(Empty())
        assert proc.wait(timeout=DEADLINE_S) == 0, (tmp_path / 'run_system.out').read_text()
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=30)
        watcher.close()

    for topic, readers in truth_readers.items():
        assert not readers & controllers, \
            f'{topic} is read by the controllers {sorted(readers & controllers)}'
    assert 'plant' in truth_readers[contract.DISTURBANCES]

    told, truth = {}, {}
    unpack = {contract.CONDITIONS: (codec.unpack_conditions, told),
              contract.DISTURBANCES: (codec.unpack_disturbances, truth)}
    with AnyReader([bag]) as reader:
        connections = [c for c in reader.connections if c.topic in unpack]
        for connection, _t, raw in reader.messages(connections=connections):
            decode, into = unpack[connection.topic]
            msg = decode(reader.deserialize(raw, connection.msgtype).data, LIMITS)
            t_s, msg = msg if connection.topic == contract.CONDITIONS else (msg.t_s, msg)
            into[round(t_s, 6)] = msg
    steps = DURATION_MIN * 6
    assert len(told) == len(truth) == steps + 1, (len(told), len(truth))
    for t_s, conditions in told.items():
        assert conditions.flow_maxima[3] > PLUG_KG_MIN, \
            f'the controllers were told of the unmeasured plug at t = {t_s} s'
        # The plant's truth: what the operator knows, until the plug.
        expected_max = PLUG_KG_MIN if t_s >= PLUG_T_S - 1e-6 else conditions.flow_maxima[3]
        assert_allclose(truth[t_s].flow_maxima[3], expected_max, atol=1e-9,
                        err_msg=f'plant-only q3 maximum at t = {t_s} s')
    record = read_record(out / 'timeseries.csv')
    q0, q3 = record.flows[-1][0], record.flows[-1][3]
    assert_allclose(q3, PLUG_KG_MIN, atol=1e-6, err_msg='the plant did not apply the plug')
    assert q0 <= PLUG_KG_MIN + 1.0, f'the TPM (q0 = {q0:.1f} kg/min) did not move to the plug'
