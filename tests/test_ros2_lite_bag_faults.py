"""Recording under faults: the recorder killed (SIGKILL) and respawned, storage files cut off
or damaged, publishers dying; what is on disk, what a repair recovers, what reads as one bag.

Truth: the sequence numbers that a publisher in this test process sent (each acknowledged by
the recorder's reliable reader), or the messages a writer was given, against what an
independent reader (rosbags' AnyReader) finds in the bag. Every ``ros2`` child runs in this
process's own ROS domain; waits are deadline loops, every process started is stopped, and no
assertion is about timing.
"""
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap

import pytest
import rclpy
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSHistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import QoSReliabilityPolicy
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from std_msgs.msg import Int32
from std_msgs.msg import String
import yaml

from ros2_lite.api import bag
from ros2_lite.api.ament import ros_environment
from ros2_lite.api.domain import unique_domain_id
from ros2_lite.api.graph import wait_for
from tank_launch.processes import ManagedProcess
from tank_launch.processes import stop_all

from cli_helpers import cli_environment, ROS2, ros2

pytestmark = [pytest.mark.slow, pytest.mark.realtime,
              pytest.mark.xdist_group('test_ros2_lite_bag_faults')]

DEADLINE_S = 30.0  # for discovery and for a recorder to show messages on disk
TOPIC = '/lite_fault_seq'


@pytest.fixture(scope='module')
def ros_env():
    return cli_environment()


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
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.matches = 0
        self.publisher = self.node.create_publisher(
            Int32, topic, QoSProfile(history=QoSHistoryPolicy.KEEP_ALL,
                                     reliability=QoSReliabilityPolicy.RELIABLE),
            event_callbacks=PublisherEventCallbacks(matched=self._matched))
        self.sent = 0

    def _matched(self, status):
        self.matches = status.total_count

    def wait_for_matches(self, total):
        """Wait until ``total`` subscriptions have ever matched.

        Counted cumulatively, because a killed recorder's reader stays matched until its lease
        runs out, at a moment no test should depend on.
        """
        def matched():
            self.executor.spin_once(timeout_sec=0.05)
            return self.matches >= total
        assert wait_for(matched, DEADLINE_S, poll_s=0.0), f'{self.matches} of {total} matches'

    def publish(self, count):
        for _ in range(count):
            self.publisher.publish(Int32(data=self.sent))
            self.sent += 1

    def acknowledged(self) -> bool:
        return self.publisher.wait_for_all_acked(Duration(seconds=DEADLINE_S))

    def close(self):
        self.executor.shutdown()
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


def messages_on_disk(path, topic=None) -> int:
    """Messages (of ``topic``) that the bag's metadata says are on disk (0 without metadata)."""
    try:
        information = bag.read_metadata(str(path))
    except ValueError:
        return 0
    if topic is None:
        return information['message_count']
    return sum(t['message_count'] for t in information['topics_with_message_count']
               if t['topic_metadata']['name'] == topic)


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
    ('mcap', ['-a']),         # the issue's command
    ('sqlite3', [TOPIC]),
])
def test_killed_recorder_loses_only_what_was_not_flushed(
        ros_env, spawn, sequence, tmp_path, storage, selection):
    """Issue 9: SIGKILL left a 0-byte bag.mcap and no metadata.yaml; every sample was lost."""
    path = tmp_path / 'bag'
    recorder = spawn('recorder', 'bag', 'record', '-s', storage, '-o', str(path), *selection)
    _started(recorder, rf"Subscribed to topic '{TOPIC}'")
    sequence.wait_for_matches(1)

    flushed = 60
    sequence.publish(flushed)
    assert sequence.acknowledged()
    # The recorder flushes at a bounded interval: these become older than the bound, on disk.
    assert wait_for(lambda: messages_on_disk(path, TOPIC) >= flushed, DEADLINE_S), (
        f'the recorder never showed {flushed} messages on disk: '
        f'{sorted(os.listdir(path)) if path.exists() else "no bag"}\n{recorder.output()}')
    unflushed = 30
    sequence.publish(unflushed)
    # Received; whether the recorder flushed them too before the kill depends on when its
    # interval ends (acknowledgements can take a heartbeat period), hence a range below.
    assert sequence.acknowledged()

    on_disk = messages_on_disk(path, TOPIC)  # the metadata follows the data: a lower bound
    os.kill(recorder.pid, signal.SIGKILL)
    assert recorder.wait(DEADLINE_S) == -signal.SIGKILL

    repaired = ros2(ros_env, 'bag', 'reindex', str(path))
    assert repaired.returncode == 0, repaired.stderr
    recovered = read_sequence(path)
    print(f'{storage}: published {sequence.sent}, on disk before the kill {on_disk}, '
          f'recovered {len(recovered)}')
    assert recovered == list(range(len(recovered)))  # in order, none missing, none twice
    assert flushed <= on_disk <= len(recovered) <= sequence.sent
    assert info_topic_count(ros_env, path) == len(recovered)


# ---------------------------------------------------------------- a respawned recorder


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_respawned_recorder_continues_the_same_bag(ros_env, spawn, sequence, tmp_path, storage):
    path = tmp_path / 'bag'
    first = spawn('first', 'bag', 'record', '-s', storage, '-o', str(path), TOPIC)
    _started(first, rf"Subscribed to topic '{TOPIC}'")
    sequence.wait_for_matches(1)
    sequence.publish(40)
    assert wait_for(lambda: messages_on_disk(path) >= 40, DEADLINE_S), first.output()
    os.kill(first.pid, signal.SIGKILL)
    assert first.wait(DEADLINE_S) == -signal.SIGKILL

    # Without --append an existing bag is refused, as rosbag2 does.
    refused = ros2(ros_env, 'bag', 'record', '-s', storage, '-o', str(path), TOPIC)
    assert refused.returncode == 1 and 'already exists' in refused.stderr
    second = spawn('second', 'bag', 'record', '-s', storage, '-o', str(path), '--append', TOPIC)
    _started(second, rf"Subscribed to topic '{TOPIC}'")
    sequence.wait_for_matches(2)
    sequence.publish(25)
    assert wait_for(lambda: messages_on_disk(path) >= 65, DEADLINE_S), second.output()
    assert second.stop(DEADLINE_S) == 0

    extension = bag._EXTENSIONS[storage]
    assert read_sequence(path) == list(range(65))
    information = bag.read_metadata(str(path))
    assert information['relative_file_paths'] == [f'bag_0{extension}', f'bag_1{extension}']
    assert [f['message_count'] for f in information['files']] == [40, 25]
    assert [t['message_count'] for t in information['topics_with_message_count']] == [65]
    info = ros2(ros_env, 'bag', 'info', str(path))
    assert f'Files:             bag_0{extension}\n{" " * 19}bag_1{extension}\n' in info.stdout
    assert info_topic_count(ros_env, path) == 65
    # What the recorders wrote is what a reindex finds.
    assert bag.reindex(str(path)) == (information, [])


def test_recorder_splits_by_duration_and_the_bag_reads_as_one(ros_env, spawn, sequence,
                                                              tmp_path):
    path = tmp_path / 'bag'
    recorder = spawn('recorder', 'bag', 'record', '-o', str(path), TOPIC,
                     '--max-bag-duration', '0.2', '--max-cache-duration', '0.5')
    _started(recorder, rf"Subscribed to topic '{TOPIC}'")
    sequence.wait_for_matches(1)
    for batch in range(3):
        # Each batch comes after the last is on disk, so at least 0.5 s of message time later:
        # more than the 0.2 s of a split.
        sequence.publish(10)
        assert wait_for(lambda: messages_on_disk(path) >= 10 * (batch + 1), DEADLINE_S)
    assert recorder.stop(DEADLINE_S) == 0
    information = bag.read_metadata(str(path))
    assert information['relative_file_paths'] == ['bag_0.mcap', 'bag_1.mcap', 'bag_2.mcap']
    assert [f['message_count'] for f in information['files']] == [10, 10, 10]
    assert read_sequence(path) == list(range(30))
    assert info_topic_count(ros_env, path) == 30


# ---------------------------------------------------------------- other nodes dying


def test_publishers_dying_lose_nothing_the_recorder_received(ros_env, spawn, sequence, tmp_path):
    path = tmp_path / 'bag'
    other = '/lite_fault_other'
    recorder = spawn('recorder', 'bag', 'record', '-o', str(path), TOPIC, other)
    _started(recorder, rf"Subscribed to topic '{TOPIC}'")
    sequence.wait_for_matches(1)
    sequence.publish(20)

    def on_disk(topic, count):
        def enough():
            try:
                topics = bag.read_metadata(str(path))['topics_with_message_count']
            except ValueError:
                return False
            return any(t['topic_metadata']['name'] == topic and t['message_count'] >= count
                       for t in topics)
        return wait_for(enough, DEADLINE_S)

    first = spawn('first_talker', 'topic', 'pub', '-r', '20', other, 'std_msgs/msg/String',
                  '{data: first}')
    _started(recorder, rf"Subscribed to topic '{other}'")
    assert on_disk(other, 3), recorder.output()
    os.kill(first.pid, signal.SIGKILL)  # a node crashes ...
    assert first.wait(DEADLINE_S) == -signal.SIGKILL
    sequence.publish(20)
    second = spawn('second_talker', 'topic', 'pub', '-r', '20', other, 'std_msgs/msg/String',
                   '{data: second}')  # ... and is started again
    _started(second, r'publishing #3: ')
    assert on_disk(TOPIC, 40), recorder.output()

    def respawn_recorded():
        try:
            return 'second' in read_sequence(path, other)
        except Exception:  # noqa: B902 - a read can meet the few ms of a flush in progress
            return False
    assert wait_for(respawn_recorded, DEADLINE_S, poll_s=0.2), recorder.output()
    assert recorder.stop(DEADLINE_S) == 0
    assert read_sequence(path) == list(range(40))
    data = read_sequence(path, other)
    firsts = data.count('first')
    assert firsts >= 3 and data == ['first'] * firsts + ['second'] * (len(data) - firsts)


# ---------------------------------------------------------------- storage files cut off


KILLED_WRITER = textwrap.dedent('''\
    """Write a bag, flush part of it, write more, and die by SIGKILL before the next flush."""
    import os
    import signal
    import sys

    from rclpy.qos import QoSProfile
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from ros2_lite.api import bag

    path, storage, flushed, unflushed = sys.argv[1], sys.argv[2], *map(int, sys.argv[3:])
    writer = bag.open_writer(path, storage, max_cache_duration=3600.0)
    connection = bag.add_topic(writer, '/s', 'std_msgs/msg/String', [QoSProfile(depth=10)])
    for i in range(flushed + unflushed):
        writer.write(connection, 10**9 + i, serialize_message(String(data=f'message-{i}')))
        if i + 1 == flushed:
            writer.flush()
    os.kill(os.getpid(), signal.SIGKILL)
    ''')


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_killed_writer_leaves_exactly_what_it_flushed_readable(tmp_path, storage):
    path = tmp_path / 'bag'
    child = subprocess.run([sys.executable, '-c', KILLED_WRITER, str(path), storage, '25', '10'],
                           env=ros_environment(), capture_output=True, text=True, timeout=60)
    assert child.returncode == -signal.SIGKILL, child.stderr
    expected = [f'message-{i}' for i in range(25)]
    # Readable as it is: the flush left complete storage and metadata that covers it ...
    assert messages_on_disk(path) == 25
    assert read_sequence(path, '/s') == expected
    # ... and a repair changes nothing of that.
    information, notes = bag.reindex(str(path))
    assert information['message_count'] == 25 and read_sequence(path, '/s') == expected
    # sqlite3 leaves the unfinished transaction's journal, which SQLite ignores or rolls back.
    assert notes in ([], ["Rolled back the unfinished transaction in 'bag_0.db3' (what was not "
                          'committed is lost)'])
    assert notes == [] or storage == 'sqlite3'


def _write_flushed_bag(path, flush_after):
    """An MCAP bag of two topics, flushed after the message indexes in ``flush_after``."""
    payloads = []
    with bag.open_writer(str(path), 'mcap') as writer:
        strings = bag.add_topic(writer, '/s', 'std_msgs/msg/String', [QoSProfile(depth=10)])
        numbers = None
        for i in range(40):
            if i == 12:  # a topic appears between chunks
                numbers = bag.add_topic(writer, '/n', 'std_msgs/msg/Int32',
                                        [QoSProfile(depth=1)])
                writer.flush()
            connection, message = ((numbers, Int32(data=1000 + i)) if numbers and i % 3 == 0
                                   else (strings, String(data=f'message-{i:04d}')))
            payloads.append((connection.topic, serialize_message(message)))
            writer.write(connection, 10**9 + i, payloads[-1][1])
            if i in flush_after:
                writer.flush()
    return payloads


def _read_all(path):
    with AnyReader([path]) as reader:
        return sorted((t, c.topic, bytes(raw)) for c, t, raw in reader.messages())


def test_reindex_recovers_every_whole_message_before_a_cut(tmp_path):
    """A storage file cut off anywhere: everything before the cut that is whole comes back."""
    original = tmp_path / 'original'
    payloads = _write_flushed_bag(original, flush_after={6, 11, 20, 21, 33})
    data = (original / 'original_0.mcap').read_bytes()
    # Where each message's record ends in the file (the payloads are unique strings/numbers).
    ends = []
    for _, payload in payloads:
        ends.append(data.index(payload, ends[-1] if ends else 0) + len(payload))
    cuts = sorted(set(range(0, len(data), 41)) | {e + d for e in ends for d in (-1, 0)})
    for cut in cuts:
        path = tmp_path / f'cut_{cut}'
        path.mkdir()
        (path / 'cut_0.mcap').write_bytes(data[:cut])
        whole = [payload for (_, payload), end in zip(payloads, ends) if end <= cut]
        try:
            information, notes = bag.reindex(str(path))
        except ValueError as error:  # not even the MCAP header is there
            assert cut < 8 and 'No readable storage file' in str(error), cut
            continue
        got = [raw for _, _, raw in _read_all(path)]
        assert got == whole, cut
        assert information['message_count'] == len(whole), cut
        assert (notes == []) == (cut == len(data)), (cut, notes)
        shutil.rmtree(path)


def test_reindex_stops_at_a_damaged_chunk(tmp_path):
    original = tmp_path / 'original'
    payloads = _write_flushed_bag(original, flush_after={6, 20})
    data = bytearray((original / 'original_0.mcap').read_bytes())
    second_chunk = data.index(payloads[8][1])  # in the chunk of messages 7..20
    data[second_chunk + 3] ^= 0xFF
    path = tmp_path / 'damaged'
    path.mkdir()
    (path / 'damaged_0.mcap').write_bytes(bytes(data))
    information, notes = bag.reindex(str(path))
    assert [raw for _, _, raw in _read_all(path)] == [p for _, p in payloads[:7]]
    assert len(notes) == 1 and 'checksum mismatch' in notes[0]
    assert information['message_count'] == 7


def test_reindex_of_a_closed_bag_reproduces_its_metadata(tmp_path):
    path = tmp_path / 'bag'
    _write_flushed_bag(path, flush_after={10})
    written = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    (path / 'metadata.yaml').unlink()
    information, notes = bag.reindex(str(path))
    assert (information, notes) == (written, [])
    assert yaml.safe_load((path / 'metadata.yaml').read_text()) == {
        'rosbag2_bagfile_information': written}


def test_the_issue_leftover_is_skipped_and_a_bag_continues_beside_it(tmp_path):
    """What the old recorder left when killed: a 0-byte bag.mcap and no metadata.yaml."""
    path = tmp_path / 'bag'
    path.mkdir()
    (path / 'bag.mcap').touch()
    result = subprocess.run([ROS2, 'bag', 'reindex', str(path)], env=ros_environment(),
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 1
    assert result.stderr.strip() == (f"No readable storage file in bag '{path}': "
                                     "Skipped 'bag.mcap': empty file")
    with bag.open_writer(str(path), 'mcap', append=True) as writer:
        assert writer.notes == ["Skipped 'bag.mcap': empty file"]
        assert writer.file_name == 'bag_0.mcap'
        connection = bag.add_topic(writer, '/s', 'std_msgs/msg/String', [QoSProfile(depth=10)])
        writer.write(connection, 10**9, serialize_message(String(data='after')))
    assert bag.read_metadata(str(path))['relative_file_paths'] == ['bag_0.mcap']
    assert read_sequence(path, '/s') == ['after']


def test_appending_checks_storage_and_that_no_one_else_writes(tmp_path):
    path = tmp_path / 'bag'
    with bag.open_writer(str(path), 'sqlite3'):
        with pytest.raises(ValueError, match='in use by another process'):
            bag.reindex(str(path))
        with pytest.raises(ValueError, match='in use by another process'):
            bag.open_writer(str(path), 'sqlite3', append=True)
    with pytest.raises(ValueError, match='is stored as sqlite3, not mcap: append to it with -s'):
        bag.open_writer(str(path), 'mcap', append=True)
    with pytest.raises(ValueError, match='must be >= 0'):
        bag.open_writer(str(tmp_path / 'other'), 'mcap', max_cache_duration=-1)


def test_size_splits_keep_every_message_in_order(tmp_path):
    path = tmp_path / 'bag'
    with bag.open_writer(str(path), 'mcap', max_bag_size=2000) as writer:
        connection = bag.add_topic(writer, '/s', 'std_msgs/msg/String', [QoSProfile(depth=10)])
        for i in range(60):
            writer.write(connection, 10**9 + i, serialize_message(String(data=f'message-{i}')))
            if i % 5 == 4:
                writer.flush()
    information = bag.read_metadata(str(path))
    assert len(information['files']) >= 3
    assert sum(f['message_count'] for f in information['files']) == 60
    assert read_sequence(path, '/s') == [f'message-{i}' for i in range(60)]


# ---------------------------------------------------------------- analysis of a split bag


def test_analyze_bag_reads_a_split_bag_as_one(tmp_path):
    from system_helpers import run_script

    whole = tmp_path / 'whole'
    run_script('run_system.py', '--structure', 'src_tracking', '--scenario', 'q1_plug',
               '--duration', '20', '--out', tmp_path / 'run', '--record', whole, '--no-plot')
    # The same messages, with their stamps, in a bag split into files of a quarter of its size.
    split = tmp_path / 'split'
    with AnyReader([whole]) as reader, bag.open_writer(
            str(split), 'mcap', max_bag_size=bag.bag_size(str(whole)) // 4) as writer:
        connections = {c.id: bag.add_topic(writer, c.topic, c.msgtype,
                                           [bag.qos_from_rosbags(q)
                                            for q in c.ext.offered_qos_profiles])
                       for c in reader.connections}
        for connection, stamp, raw in reader.messages():
            writer.write(connections[connection.id], stamp, raw)
    files = bag.read_metadata(str(split))['relative_file_paths']
    assert len(files) >= 3, files
    for name in ('whole', 'split'):
        run_script('analyze_bag.py', tmp_path / name, '--out', tmp_path / f'{name}_analysis',
                   '--no-plot')
    assert (tmp_path / 'split_analysis' / 'timeseries.csv').read_text() == \
        (tmp_path / 'whole_analysis' / 'timeseries.csv').read_text()
    metrics = {}
    for name in ('whole', 'split'):
        metrics[name] = json.loads(
            (tmp_path / f'{name}_analysis' / 'metrics.json').read_text())['src_tracking']
        metrics[name].pop('scenario')  # the bag's directory name
    assert metrics['split'] == metrics['whole']


def _children(pid) -> dict[int, list[bytes]]:
    """Command lines of the running children of process ``pid``, by PID (from /proc)."""
    children = {}
    for entry in filter(str.isdigit, os.listdir('/proc')):
        try:
            with open(f'/proc/{entry}/stat') as stat:
                # The command name (2nd field) may hold spaces: count fields after its ')'.
                if int(stat.read().rsplit(')', 1)[1].split()[1]) != pid:
                    continue
            with open(f'/proc/{entry}/cmdline', 'rb') as cmdline:
                children[int(entry)] = cmdline.read().split(b'\0')
        except (OSError, IndexError, ValueError):
            continue  # gone meanwhile
    return children


def test_the_issue_run_killed_recorder_analyses_to_what_was_published(tmp_path):
    """Issue 9 end to end: the recorder of a real-time run at x60 killed after ~90 samples."""
    from std_msgs.msg import Float64MultiArray
    from system_helpers import env, LevelsWatcher, read_record, run_script, SCRIPTS
    from tank_msgs_py import contract
    from tank_msgs_py.ros_qos import topic_qos

    path = tmp_path / 'bag'
    watcher = LevelsWatcher()
    published = {}
    watcher.node.create_subscription(
        Float64MultiArray, contract.LEVELS,
        lambda msg: published.setdefault(round(msg.data[0] / 10.0),
                                         list(msg.data[1:(len(msg.data) + 1) // 2])),
        topic_qos(contract.LEVELS))
    system = ManagedProcess(
        'system', [sys.executable, str(SCRIPTS / 'run_system.py'), '--structure', 'src_bias',
                   '--scenario', 'q1_plug', '--duration', '40', '--realtime', '--speed', '60',
                   '--out', str(tmp_path / 'run'), '--record', str(path), '--no-plot',
                   '--domain-id', str(unique_domain_id())],
        env(), log_path=tmp_path / 'system.log')

    def spin():
        watcher.executor.spin_once(timeout_sec=0.02)

    def received(count):
        spin()
        return len(published) >= count

    def levels_on_disk():
        spin()  # meanwhile, take in what was published
        try:
            topics = bag.read_metadata(str(path))['topics_with_message_count']
        except ValueError:
            return 0
        return next((t['message_count'] for t in topics
                     if t['topic_metadata']['name'] == contract.LEVELS), 0)
    try:
        system.start()
        assert wait_for(lambda: levels_on_disk() >= 90, 60, poll_s=0.0), system.output()
        # The start script's own `ros2 bag record`, killed by its PID.
        recorders = [pid for pid, argv in _children(system.pid).items()
                     if any(argv[i:i + 2] == [b'bag', b'record'] for i in range(len(argv)))]
        assert len(recorders) == 1, recorders
        os.kill(recorders[0], signal.SIGKILL)
        on_disk = levels_on_disk()
        # Everything on disk was published before: the watcher (reliable) gets it too.
        assert wait_for(lambda: received(on_disk), DEADLINE_S, poll_s=0.0)
    finally:
        system.stop(30.0)  # it may have stopped by itself: its recorder died
        watcher.close()
    repaired = subprocess.run([ROS2, 'bag', 'reindex', str(path)], env=env(),
                              capture_output=True, text=True, timeout=60)
    assert repaired.returncode == 0, repaired.stderr
    run_script('analyze_bag.py', path, '--out', tmp_path / 'analysis', '--no-plot')
    record = read_record(tmp_path / 'analysis' / 'timeseries.csv')
    print(f'levels samples on disk before the kill: {on_disk}, complete samples recovered: '
          f'{len(record)}')
    # A sample row needs the flows of the next sample too: at most the last two are cut.
    assert len(record) >= on_disk - 2 >= 88
    for k in range(len(record)):
        assert record.levels[k] == published[k], k
