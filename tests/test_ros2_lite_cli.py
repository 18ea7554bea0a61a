"""System tests of the installed ``ros2`` command (ros2_lite) against running nodes.

Every test runs the real ``.venv/bin/ros2`` in subprocesses, in a ROS domain of its own
(``unique_domain_id``) restricted to localhost. Nothing waits a fixed time: tests wait for
output lines or for the graph with deadlines, and every process started is stopped with SIGTERM
at teardown. No assertion is about timing.
"""
import os
import re
import signal
import sys
import textwrap

import pytest
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
import yaml

from ros2_lite.api import bag
from ros2_lite.api.graph import wait_for
from ros2_lite.api.interfaces import get_message
from tank_launch.processes import ManagedProcess
from tank_launch.processes import stop_all

from cli_helpers import cli_environment, ROS2, ros2

#: Its tests share a module-scoped fixture: one xdist worker builds it (conftest.py).
pytestmark = pytest.mark.xdist_group('test_ros2_lite_cli')

DEADLINE_S = 20.0         # for anything that needs discovery (outliers of ~3 s here)
TOPIC_WAIT = ['--spin-time', '10']  # verbs return as soon as the topic is discovered


@pytest.fixture(scope='module')
def ros_env():
    return cli_environment()


def ros2_until(env, predicate, *args, timeout_s=DEADLINE_S):
    """Run ``ros2 args...`` again and again until ``predicate(result)``; return the result."""
    results = []

    def attempt():
        results.append(ros2(env, *args))
        return predicate(results[-1])
    assert wait_for(attempt, timeout_s, poll_s=0.0), results[-1]
    return results[-1]


@pytest.fixture
def spawn(ros_env, tmp_path):
    """Start ``ros2`` processes (logged to tmp_path); all are stopped at teardown."""
    started = []

    def start(name, *args, env=None):
        process = ManagedProcess(name, [ROS2, *args], env or ros_env,
                                 log_path=tmp_path / f'{name}.log')
        started.append(process.start())
        return process
    yield start
    stop_all(started)


def _started(process, pattern, timeout_s=DEADLINE_S):
    """Wait for ``pattern`` in the process output; fail with the output if it never comes."""
    match = process.wait_for_output(pattern, timeout_s)
    assert match, f'{process!r} did not print {pattern!r}:\n{process.output()}'
    return match


@pytest.fixture(scope='module')
def talker(ros_env, tmp_path_factory):
    """A 10 Hz std_msgs/String talker on /lite_chatter, as a node named lite_talker."""
    process = ManagedProcess(
        'talker', [ROS2, 'topic', 'pub', '-r', '10', '-n', 'lite_talker', '/lite_chatter',
                   'std_msgs/msg/String', '{data: hello}'],
        ros_env, log_path=tmp_path_factory.mktemp('talker') / 'talker.log')
    with process:
        _started(process, r'publishing #1: ')
        yield process


# ---------------------------------------------------------------- topic list / node list / info


def test_topic_list_shows_topics_with_types(ros_env, talker):
    result = ros2_until(
        ros_env, lambda r: '/lite_chatter [std_msgs/msg/String]' in r.stdout.splitlines(),
        'topic', 'list', '-t', '--spin-time', '0.5')
    assert result.returncode == 0
    assert '/rosout [rcl_interfaces/msg/Log]' in result.stdout.splitlines()
    plain = ros2_until(ros_env, lambda r: '/lite_chatter' in r.stdout.splitlines(),
                       'topic', 'list', '--spin-time', '0.5')
    assert all('[' not in line for line in plain.stdout.splitlines())


def test_node_list_shows_nodes_and_hides_cli_nodes(ros_env, talker):
    result = ros2_until(ros_env, lambda r: '/lite_talker' in r.stdout.splitlines(),
                        'node', 'list', '--spin-time', '0.5')
    assert not any(line.startswith('/_') for line in result.stdout.splitlines())
    hidden = ros2(ros_env, 'node', 'list', '-a', '--spin-time', '0.1')
    assert any(line.startswith('/_ros2cli_') for line in hidden.stdout.splitlines())


def test_topic_info_counts_publishers_and_subscriptions(ros_env, spawn):
    _started(spawn('info_pub', 'topic', 'pub', '-r', '10', '/lite_info', 'std_msgs/msg/Bool'),
             r'publishing #1: ')
    result = ros2(ros_env, 'topic', 'info', '/lite_info', *TOPIC_WAIT)
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines() == [
        'Type: std_msgs/msg/Bool', 'Publisher count: 1', 'Subscription count: 0']


# ---------------------------------------------------------------- echo


@pytest.mark.parametrize('options, expected', [
    ([], 'data: hello\n---\n'),
    (['--csv'], 'hello\n'),
    (['std_msgs/msg/String'], 'data: hello\n---\n'),
])
def test_echo_once_prints_like_ros2cli(ros_env, talker, options, expected):
    result = ros2(ros_env, 'topic', 'echo', '--once', '/lite_chatter', *options, *TOPIC_WAIT)
    assert (result.returncode, result.stdout) == (0, expected), result.stderr


@pytest.mark.parametrize('options', [
    [],  # the publisher's transient_local durability is discovered and matched
    ['geometry_msgs/msg/PoseStamped', '--qos-durability', 'transient_local'],
])
def test_echo_receives_the_latched_message(ros_env, spawn, options):
    # Published once; the next one would come after 100 s: only durability can deliver it.
    _started(spawn('latcher', 'topic', 'pub', '--qos-durability', 'transient_local',
                   '-r', '0.01', '/lite_latched', 'geometry_msgs/msg/PoseStamped',
                   '{header: {frame_id: map}, pose: {position: {x: 1.5}}}'), r'publishing #1: ')
    result = ros2(ros_env, 'topic', 'echo', '--once', '/lite_latched', *options, *TOPIC_WAIT)
    assert result.returncode == 0, result.stderr
    echoed = yaml.safe_load(result.stdout.split('---')[0])
    assert echoed['header']['frame_id'] == 'map'
    assert echoed['pose']['position'] == {'x': 1.5, 'y': 0.0, 'z': 0.0}


# ---------------------------------------------------------------- pub


@pytest.mark.parametrize('options, count', [(['--once'], 1), (['-t', '3', '-r', '20'], 3)])
def test_pub_waits_for_a_subscriber_then_publishes(ros_env, spawn, options, count):
    # A reliable echo, so that nothing published after the match can be lost.
    echo = spawn('echo', 'topic', 'echo', '/lite_pub', 'std_msgs/msg/Int32',
                 '--qos-reliability', 'reliable', '--spin-time', '0')
    result = ros2(ros_env, 'topic', 'pub', *options, '--max-wait-time-secs', str(DEADLINE_S),
                  '/lite_pub', 'std_msgs/msg/Int32', '{data: 7}')
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert 'publisher: beginning loop' in lines
    assert [line for line in lines if line.startswith('publishing #')] == [
        f'publishing #{n}: std_msgs.msg.Int32(data=7)' for n in range(1, count + 1)]
    _started(echo, r'(^data: 7\n---\n){%d}' % count)
    assert echo.stop() == 0
    assert echo.output().count('data: 7\n---') == count


def test_pub_gives_up_when_no_subscriber_matches_in_time(ros_env):
    result = ros2(ros_env, 'topic', 'pub', '--once', '--max-wait-time-secs', '0.3',
                  '/lite_nobody', 'std_msgs/msg/Empty')
    assert result.returncode == 1
    assert "Timed out waiting for 1 matching subscription(s) on '/lite_nobody'" in result.stderr
    assert 'publisher: beginning loop' not in result.stdout


# ---------------------------------------------------------------- hz


def test_hz_prints_the_rate_in_ros2cli_format(spawn, talker):
    hz = spawn('hz', 'topic', 'hz', '/lite_chatter', *TOPIC_WAIT)
    _started(hz, r'^average rate: \d+\.\d{3}\n\tmin: \d+\.\d{3}s max: \d+\.\d{3}s '
                 r'std dev: \d+\.\d{5}s window: \d+$')
    assert hz.stop() == 0


# ---------------------------------------------------------------- errors


@pytest.fixture(scope='module')
def demo_prefix(tmp_path_factory):
    """An install prefix with package demo_pkg and a Python node ``talker`` in lib/demo_pkg."""
    prefix = tmp_path_factory.mktemp('prefix')
    marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages'
    marker.mkdir(parents=True)
    (marker / 'demo_pkg').touch()
    (prefix / 'lib' / 'demo_pkg').mkdir(parents=True)
    node = prefix / 'lib' / 'demo_pkg' / 'talker'
    # The shebang's python3 is not the venv's: `ros2 run` must run it with the venv python.
    node.write_text(textwrap.dedent('''\
        #!/usr/bin/env python3
        """Demo node: print argv, publish until stopped, say so when stopped cleanly."""
        import sys

        import rclpy
        from rclpy.executors import ExternalShutdownException
        from std_msgs.msg import String


        def main(args=None):
            rclpy.init(args=args)
            node = rclpy.create_node('demo_talker')
            try:
                publisher = node.create_publisher(String, 'demo', 10)
                node.create_timer(0.1, lambda: publisher.publish(String(data='hi')))
                print('argv:', sys.argv[1:], flush=True)
                rclpy.spin(node)
            except (KeyboardInterrupt, ExternalShutdownException):
                pass
            finally:
                node.destroy_node()
                rclpy.try_shutdown()
            print('stopped cleanly', flush=True)


        if __name__ == '__main__':
            main()
        '''))
    node.chmod(0o755)
    return str(prefix)


@pytest.fixture
def demo_env(ros_env, demo_prefix):
    """``ros_env`` with the demo prefix in front of the venv's."""
    return dict(ros_env, AMENT_PREFIX_PATH=os.pathsep.join([demo_prefix, sys.prefix]))


@pytest.mark.parametrize('args, error', [
    (['topic', 'echo', '/lite_none', '--spin-time', '0.3'],
     'Could not determine the type for the passed topic'),
    (['topic', 'info', '/lite_none', '--spin-time', '0.3'], "Unknown topic '/lite_none'"),
    (['topic', 'pub', '--once', '/x', 'std_msgs/msg/Nope', '{}'],
     "The passed message type 'std_msgs/msg/Nope' is invalid: package 'std_msgs' has no "
     "message 'Nope'"),
    (['topic', 'pub', '--once', '/x', 'nope_msgs/Foo'], "The passed message type "
                                                        "'nope_msgs/Foo' is invalid"),
    (['topic', 'pub', '--once', '/x', 'std_msgs/msg/Float64', '{data: 1'],
     "Malformed YAML values '{data: 1'"),
    (['topic', 'pub', '--once', '/x', 'std_msgs/msg/Float64', '[1, 2]'],
     'The passed value needs to be a dictionary in YAML format'),
    (['topic', 'pub', '--once', '/x', 'std_msgs/msg/Float64', '{dat: 1}'],
     "Failed to populate field: 'std_msgs/msg/Float64' has no field 'dat' (fields: data)"),
    (['topic', 'pub', '--once', '/x', 'std_msgs/msg/Float64', '{data: abc}'],
     "Failed to populate field: field 'data': expected a number, got 'abc'"),
    (['topic', 'echo', 'bad name!'], 'topic name'),
    (['bag', 'info', '/nonexistent/bag'], "Bag '/nonexistent/bag' does not exist"),
    (['bag', 'play', '/nonexistent/bag'], "Bag '/nonexistent/bag' does not exist"),
    (['bag', 'record'], 'Invalid choice: Must specify topic(s), --all or --regex'),
    (['run', 'nope_pkg', 'talker'], "Package 'nope_pkg' not found"),
    (['run', 'demo_pkg', 'nope'], 'No executable found'),
])
def test_bad_arguments_give_one_line_and_exit_code_1(demo_env, args, error):
    result = ros2(demo_env, *args)
    assert result.returncode == 1, result
    assert error in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert 'Traceback' not in result.stderr


def test_unknown_verb_is_an_argparse_error(ros_env):
    result = ros2(ros_env, 'topic', 'fly')
    assert result.returncode == 2
    assert "invalid choice: 'fly'" in result.stderr


# ---------------------------------------------------------------- run


def test_run_execs_the_node_with_its_arguments_and_sigterm_reaches_it(demo_env, demo_prefix,
                                                                      tmp_path):
    node = ManagedProcess(
        'run', [ROS2, 'run', 'demo_pkg', 'talker', 'a', '--ros-args', '-r',
                '__node:=lite_renamed'], demo_env, log_path=tmp_path / 'run.log')
    with node:
        _started(node, r"^argv: \['a', '--ros-args', '-r', '__node:=lite_renamed'\]$")
        # The ros2 process became the node (exec): its PID runs the script with this python.
        with open(f'/proc/{node.pid}/cmdline', 'rb') as cmdline:
            argv = cmdline.read().split(b'\0')
        assert argv[:2] == [sys.executable.encode(),
                            os.path.join(demo_prefix, 'lib', 'demo_pkg', 'talker').encode()]
        ros2_until(demo_env, lambda r: '/lite_renamed' in r.stdout.splitlines(),
                   'node', 'list', '--spin-time', '0.5')
    assert node.poll() == 0
    assert 'stopped cleanly' in node.output()


# ---------------------------------------------------------------- bag record / info / play


def _metadata(path):
    with open(os.path.join(path, 'metadata.yaml')) as metadata_file:
        return yaml.safe_load(metadata_file)['rosbag2_bagfile_information']


@pytest.mark.parametrize('storage, stop_signal, extension', [
    ('mcap', signal.SIGTERM, '.mcap'),
    ('sqlite3', signal.SIGINT, '.db3'),
])
def test_bag_record_writes_a_genuine_rosbag2_bag(ros_env, spawn, tmp_path, storage,
                                                 stop_signal, extension):
    bag_path = str(tmp_path / 'recorded')
    _started(spawn('latcher', 'topic', 'pub', '--qos-durability', 'transient_local', '-r', '0.01',
                   '/lite_bag_latched', 'std_msgs/msg/String', '{data: config}'),
             r'publishing #1: ')
    recorder = spawn('recorder', 'bag', 'record', '-s', storage, '-o', bag_path,
                     '/lite_bag_points', '/lite_bag_latched')
    _started(recorder, r"Subscribed to topic '/lite_bag_latched'")
    # `pub -t` waits until the recorder has subscribed (it needs the publisher to exist first).
    published = ros2(ros_env, 'topic', 'pub', '-t', '5', '-r', '20', '--max-wait-time-secs',
                     str(DEADLINE_S), '/lite_bag_points', 'geometry_msgs/msg/PointStamped',
                     '{header: {frame_id: f}, point: {x: 1.5}}')
    assert published.returncode == 0, published.stderr
    os.kill(recorder.pid, stop_signal)
    assert recorder.wait(DEADLINE_S) == 0, recorder.output()

    # Independent reader: rosbags' AnyReader checks the type hashes and deserializes.
    with AnyReader([tmp_path / 'recorded']) as reader:
        received = {}
        for connection, _, raw in reader.messages():
            received.setdefault(connection.topic, []).append(
                reader.deserialize(raw, connection.msgtype))
    assert [(m.header.frame_id, m.point.x) for m in received['/lite_bag_points']] == [
        ('f', 1.5)] * 5
    assert [m.data for m in received['/lite_bag_latched']] == ['config']

    info = _metadata(bag_path)
    assert info['version'] == 9
    assert info['storage_identifier'] == storage
    assert info['message_count'] == 6
    assert info['duration']['nanoseconds'] >= 0
    assert info['starting_time']['nanoseconds_since_epoch'] > 0
    # rosbag2's split naming, <name>_<index>, also for a bag of one file.
    assert info['relative_file_paths'] == ['recorded_0' + extension]
    assert info['files'][0]['path'] == 'recorded_0' + extension
    assert info['files'][0]['message_count'] == 6
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    assert {name: t['message_count'] for name, t in topics.items()} == {
        '/lite_bag_points': 5, '/lite_bag_latched': 1}
    points, latched = topics['/lite_bag_points'], topics['/lite_bag_latched']
    assert points['topic_metadata']['type'] == 'geometry_msgs/msg/PointStamped'
    assert points['topic_metadata']['serialization_format'] == 'cdr'
    assert points['topic_metadata']['type_description_hash'].startswith('RIHS01_')
    assert [q['durability'] for q in points['topic_metadata']['offered_qos_profiles']] == [
        'volatile']
    assert [(q['durability'], q['reliability'])
            for q in latched['topic_metadata']['offered_qos_profiles']] == [
        ('transient_local', 'reliable')]

    result = ros2(ros_env, 'bag', 'info', bag_path)
    assert result.returncode == 0, result.stderr
    assert f'Storage id:        {storage}' in result.stdout
    assert 'Messages:          6' in result.stdout
    assert re.search(r'Topic: /lite_bag_points \| Type: geometry_msgs/msg/PointStamped \| '
                     r'Count: 5 \| Serialization Format: cdr', result.stdout)


@pytest.fixture
def written_bag(tmp_path):
    """A bag written with the api: a volatile topic and a transient_local (latched) one."""
    from rclpy.qos import QoSDurabilityPolicy, QoSProfile
    path = str(tmp_path / 'to_play')
    writer = bag.open_writer(path, 'mcap')
    points = bag.add_topic(writer, '/lite_play_points', 'geometry_msgs/msg/PointStamped',
                           [QoSProfile(depth=10)])
    latched = bag.add_topic(
        writer, '/lite_play_latched', 'std_msgs/msg/String',
        [QoSProfile(depth=1, durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)])
    point_class, string_class = (get_message('geometry_msgs/msg/PointStamped'),
                                 get_message('std_msgs/msg/String'))
    start = 1_000_000_000_000
    writer.write(latched, start, serialize_message(string_class(data='config')))
    for i in range(5):
        msg = point_class()
        msg.header.frame_id, msg.point.x = 'played', float(i)
        writer.write(points, start + (i + 1) * 50_000_000, serialize_message(msg))
    writer.close()
    return path


def test_bag_play_replays_raw_messages_with_recorded_qos_and_clock(ros_env, spawn, written_bag):
    player = spawn('player', 'bag', 'play', written_bag, '--loop', '-r', '2', '--clock', '20')
    echoed = ros2(ros_env, 'topic', 'echo', '--once', '/lite_play_points', *TOPIC_WAIT)
    assert echoed.returncode == 0, echoed.stderr
    point = yaml.safe_load(echoed.stdout.split('---')[0])
    assert point['header']['frame_id'] == 'played'
    assert point['point']['x'] in {0.0, 1.0, 2.0, 3.0, 4.0}

    clock = ros2(ros_env, 'topic', 'echo', '--once', '/clock', *TOPIC_WAIT)
    assert clock.returncode == 0, clock.stderr
    assert yaml.safe_load(clock.stdout.split('---')[0])['clock']['sec'] >= 1000

    # The latched topic is replayed transient_local, so a late subscriber still gets it.
    latched = ros2(ros_env, 'topic', 'echo', '--once', '/lite_play_latched', *TOPIC_WAIT)
    assert (latched.returncode, latched.stdout) == (0, 'data: config\n---\n'), latched.stderr
    info = ros2(ros_env, 'topic', 'info', '-v', '/lite_play_latched', *TOPIC_WAIT)
    assert 'Durability: TRANSIENT_LOCAL' in info.stdout
    assert player.poll() is None and player.stop() == 0


def test_bag_play_without_loop_ends_by_itself(ros_env, written_bag):
    result = ros2(ros_env, 'bag', 'play', written_bag, '-r', '10')
    assert result.returncode == 0, result.stderr


def test_bag_verbs_refuse_an_existing_output_and_unknown_topics(ros_env, written_bag):
    record = ros2(ros_env, 'bag', 'record', '-o', written_bag, '/lite_x')
    assert record.returncode == 1
    assert record.stderr.strip() == f"Output folder '{written_bag}' already exists."
    play = ros2(ros_env, 'bag', 'play', written_bag, '--topics', '/lite_x')
    assert play.returncode == 1
    assert play.stderr.strip() == (f"No topic to play in bag '{written_bag}' "
                                   '(asked for: /lite_x)')
