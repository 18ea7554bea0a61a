"""Recording under faults: the recorder killed (SIGKILL), and what a repair recovers.

Truth: the sequence numbers that a publisher in this test process sent, each acknowledged by
the recorder's reliable reader, against what an independent reader (rosbags' AnyReader) finds
in the bag. Every ``ros2`` child runs in this process's own ROS domain; waits are deadline
loops, every process started is stopped, and no assertion is about timing.
"""
import os
import re
import signal
import subprocess
import sys

import pytest
import rclpy
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.qos import QoSHistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import QoSReliabilityPolicy
from rosbags.highlevel import AnyReader
from std_msgs.msg import Int32

from ros2_lite.api import bag
from ros2_lite.api.ament import ros_environment
from ros2_lite.api.domain import unique_domain_id
from ros2_lite.api.graph import wait_for
from ros2_lite.api.processes import ManagedProcess
from ros2_lite.api.processes import stop_all

ROS2 = os.path.join(os.path.dirname(sys.executable), 'ros2')
DEADLINE_S = 30.0  # for discovery and for a recorder to show messages on disk
TOPIC = '/lite_fault_seq'


@pytest.fixture(scope='module')
def ros_env():
    """Environment of every child: this process's own domain, localhost only."""
    assert os.path.exists(ROS2), 'run scripts/bootstrap.sh to install the ros2 command'
    return ros_environment(domain_id=unique_domain_id(), localhost_only=True)


def ros2(env, *args, timeout=60.0) -> subprocess.CompletedProcess:
    """Run ``ros2 args...`` to completion and return its result (text output)."""
    return subprocess.run([ROS2, *args], env=env, capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture
def spawn(ros_env, tmp_path):
    """Start ``ros2`` processes (logged to tmp_path); all are stopped at teardown."""
    started = []

    def start(name, *args):
        process = ManagedProcess(name, [ROS2, *args], ros_env,
                                 log_path=tmp_path / f'{name}.log')
        started.append(process.start())
        return process
    yield start
    stop_all(started)


class SequencePublisher:
    """A node in this test process that publishes Int32 0, 1, 2, ... reliably, keeping all.

    Reliable and keep-all, so that an acknowledged sample is one the recorder's reader holds.
    """

    def __init__(self, topic):
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        self.context = Context()
        rclpy.init(context=self.context, domain_id=unique_domain_id())
        self.node = rclpy.create_node('lite_fault_publisher', context=self.context)
        self.publisher = self.node.create_publisher(Int32, topic, QoSProfile(
            history=QoSHistoryPolicy.KEEP_ALL, reliability=QoSReliabilityPolicy.RELIABLE))
        self.sent = 0

    def wait_for_subscribers(self, count):
        assert wait_for(lambda: self.publisher.get_subscription_count() >= count, DEADLINE_S)

    def publish(self, count):
        for _ in range(count):
            self.publisher.publish(Int32(data=self.sent))
            self.sent += 1

    def acknowledged(self) -> bool:
        return self.publisher.wait_for_all_acked(Duration(seconds=DEADLINE_S))

    def close(self):
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def sequence():
    publisher = SequencePublisher(TOPIC)
    yield publisher
    publisher.close()


def _started(process, pattern, timeout_s=DEADLINE_S):
    match = process.wait_for_output(pattern, timeout_s)
    assert match, f'{process!r} did not print {pattern!r}:\n{process.output()}'
    return match


def messages_on_disk(path) -> int:
    """Messages that the bag's metadata says are on disk (0 while it has no metadata)."""
    try:
        return bag.read_metadata(str(path))['message_count']
    except ValueError:
        return 0


def read_sequence(path, topic=TOPIC) -> list[int]:
    """The Int32 values of ``topic`` in the bag, in bag order, by an independent reader."""
    with AnyReader([path]) as reader:
        connections = [c for c in reader.connections if c.topic == topic]
        return [reader.deserialize(raw, c.msgtype).data
                for c, _, raw in reader.messages(connections=connections)]


def info_topic_count(env, path, topic=TOPIC) -> int:
    """The message count of ``topic`` that ``ros2 bag info`` prints."""
    result = ros2(env, 'bag', 'info', str(path))
    assert result.returncode == 0, result.stderr
    return int(re.search(rf'Topic: {topic} \| .* \| Count: (\d+) \|', result.stdout).group(1))


@pytest.mark.parametrize('storage, selection', [
    ('mcap', ['-a']),         # the command
    ('sqlite3', [TOPIC]),
])
def test_killed_recorder_loses_only_what_was_not_flushed(
        ros_env, spawn, sequence, tmp_path, storage, selection):
    """Issue 9: SIGKILL left a 0-byte bag.mcap and no metadata.yaml; every sample was lost."""
    path = tmp_path / 'bag'
    recorder = spawn('recorder', 'bag', 'record', '-s', storage, '-o', str(path), *selection)
    _started(recorder, rf"Subscribed to topic '{TOPIC}'")
    sequence.wait_for_subscribers(1)

    flushed = 60
    sequence.publish(flushed)
    assert sequence.acknowledged()
    # The recorder flushes at a bounded interval: these become older than the bound, on disk.
    assert wait_for(lambda: messages_on_disk(path) >= flushed, DEADLINE_S), (
        f'the recorder never showed {flushed} messages on disk: '
        f'{sorted(os.listdir(path)) if path.exists() else "no bag"}\n{recorder.output()}')
    unflushed = 30
    sequence.publish(unflushed)  # received (acknowledged), probably still in the recorder's cache
    assert sequence.acknowledged()

    os.kill(recorder.pid, signal.SIGKILL)
    assert recorder.wait(DEADLINE_S) == -signal.SIGKILL

    repaired = ros2(ros_env, 'bag', 'reindex', str(path))
    assert repaired.returncode == 0, repaired.stderr
    recovered = read_sequence(path)
    print(f'{storage}: published {sequence.sent}, on disk before the kill {flushed}, '
          f'recovered {len(recovered)}')
    assert recovered == list(range(len(recovered)))  # in order, none missing, none twice
    assert flushed <= len(recovered) <= sequence.sent
    assert info_topic_count(ros_env, path) == len(recovered)
