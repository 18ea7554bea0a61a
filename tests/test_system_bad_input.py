"""Bad input on every subscribed topic is logged as a clear error and ignored.

For each case a lockstep run is started and the test publishes the bad message on the
topic (with the topic's own QoS) again and again until the run ends. The run must complete,
the receiving node must log the reason, and the record must equal the in-process
simulation of the same run bit for bit: the bad input changed no state.
"""
import math
import os
import subprocess
import sys
import time

import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import Float64, Float64MultiArray, String

from ros2_lite.api.domain import unique_domain_id
from system_helpers import assert_records_equal, env, read_record, run_script, SCRIPTS
from tank_msgs_py import contract
from tank_msgs_py.ros_qos import topic_qos

NAN, INF = math.nan, math.inf
ARGS = ['--structure', 'src_tracking', '--scenario', 'q3_plug', '--duration', 120, '--no-plot']

# (case id, topic, type, data, node whose log says why, expected words)
CASES = [
    ('setpoint_nan', contract.FLOW_SETPOINTS, Float64MultiArray, [0.0, 0, NAN, 4500.0],
     'plant', 'not a finite number'),
    ('setpoint_negative', contract.FLOW_SETPOINTS, Float64MultiArray, [0.0, 3, -5.0],
     'plant', 'negative flow'),
    ('setpoint_above_max', contract.FLOW_SETPOINTS, Float64MultiArray, [0.0, 3, 1e5],
     'plant', 'above the maximum'),
    ('setpoint_bad_index', contract.FLOW_SETPOINTS, Float64MultiArray, [0.0, 7, 100.0],
     'plant', 'first flow index 7 outside 0..3'),
    ('setpoint_too_many', contract.FLOW_SETPOINTS, Float64MultiArray, [0.0, 2, 1.0, 1.0, 1.0],
     'plant', 'exceed q0..q3'),
    ('conditions_length', contract.CONDITIONS, Float64MultiArray, [0.0, 1.0, 4500.0],
     'plant', 'expected 10 values, got 3'),
    ('conditions_structure', contract.CONDITIONS, Float64MultiArray,
     [0.0, 9.0, 4500.0, 9000.0, 9000.0, 9000.0, 9000.0, 4.0, 4.0, 4.0], 'src_tank_2',
     'structure code 9 outside'),
    ('levels_inf', contract.LEVELS, Float64MultiArray, [0.0, 4.0, INF, 4.0], 'src_tank_2',
     'not a finite number'),
    ('levels_length', contract.LEVELS, Float64MultiArray, [0.0, 4.0, 4.0], 'supervisor',
     'expected 4 values, got 3'),
    ('applied_negative', contract.APPLIED_FLOWS, Float64MultiArray,
     [0.0, 4500.0, -1.0, 4500.0, 4500.0], 'src_tank_1', 'negative flow'),
    ('demand_above_max', contract.tank_topic(2), Float64MultiArray,
     [0.0, 4500.0, 20000.0, 4500.0, 0.0, 0.0, 0.0], 'src_tank_1', 'above the maximum'),
    ('cmd_structure_unknown', contract.CMD_STRUCTURE, String, 'bogus', 'supervisor',
     "unknown structure 'bogus'"),
    ('cmd_flow_max_index', contract.CMD_FLOW_MAX, Float64MultiArray, [7.0, 100.0],
     'supervisor', 'flow index 7 outside 0..3'),
    ('cmd_flow_max_negative', contract.CMD_FLOW_MAX, Float64MultiArray, [3.0, -5.0],
     'supervisor', 'negative flow'),
    ('cmd_flow_max_nan', contract.CMD_FLOW_MAX, Float64MultiArray, [3.0, NAN],
     'supervisor', 'not a finite number'),
    ('cmd_flow_max_length', contract.CMD_FLOW_MAX, Float64MultiArray, [3.0],
     'supervisor', 'expected 2 values, got 1'),
    ('cmd_tpm_inf', contract.CMD_TPM_SETPOINT, Float64, INF, 'supervisor',
     'not a finite number'),
    ('cmd_tpm_above_max', contract.CMD_TPM_SETPOINT, Float64, 20000.0, 'supervisor',
     'above the maximum'),
    ('cmd_level_tank', contract.CMD_LEVEL_SETPOINT, Float64MultiArray, [0.0, 4.0],
     'supervisor', 'tank 0 outside 1..3'),
    ('cmd_level_high', contract.CMD_LEVEL_SETPOINT, Float64MultiArray, [2.0, 50.0],
     'supervisor', 'outside 0..8.0 m'),
]


@pytest.fixture(scope='module')
def clean_run(tmp_path_factory):
    out = tmp_path_factory.mktemp('clean')
    run_script('simulate.py', *ARGS, '--out', out)
    return read_record(out / 'timeseries.csv')


@pytest.fixture(scope='module')
def ros_context():
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    context = Context()
    rclpy.init(context=context, domain_id=unique_domain_id())
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)


def make_message(msg_type, data):
    msg = msg_type()
    msg.data = data if msg_type is not Float64MultiArray else [float(x) for x in data]
    return msg


@pytest.mark.parametrize('case,topic,msg_type,data,node_log,words', CASES,
                         ids=[c[0] for c in CASES])
def test_bad_input_is_logged_and_ignored(tmp_path, clean_run, ros_context, case, topic,
                                         msg_type, data, node_log, words):
    node = rclpy.create_node(f'inject_{case}', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    publisher = node.create_publisher(msg_type, topic, topic_qos(topic))
    out = tmp_path / 'run'
    console = tmp_path / 'run_system.out'
    with open(console, 'w') as sink:
        proc = subprocess.Popen(
            [sys.executable, str(SCRIPTS / 'run_system.py'), *map(str, ARGS), '--out',
             str(out), '--domain-id', str(unique_domain_id())],
            env=env(), stdout=sink, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 120
        sent = 0
        while proc.poll() is None and time.monotonic() < deadline:
            if publisher.get_subscription_count() > 0:
                publisher.publish(make_message(msg_type, data))
                sent += 1
            # About 20 messages a second: enough to land many times in a run, not a flood.
            executor.spin_once(timeout_sec=0.05)
        proc.wait(timeout=60)
        output = console.read_text()
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=30)
        executor.shutdown()
        node.destroy_node()
    assert proc.returncode == 0, f'run failed with bad input on {topic}:\n{output}'
    assert sent > 0, f'no subscriber of {topic} was ever matched'
    log = (out / 'logs' / f'src_tracking_{node_log}.log').read_text()
    assert 'ignored' in log and words in log, (
        f'{node_log} did not log the reason "{words}" for {case}:\n{log[-2000:]}')
    assert_records_equal(read_record(out / 'timeseries.csv'), clean_run, atol=0.0,
                         what=f'run with {case} injected')
