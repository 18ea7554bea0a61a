"""Unit tests of ros2_lite.api: no ROS graph, no subprocess except where a test says so."""
import argparse
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from rclpy.duration import Duration
from rclpy.duration import Infinite
from rclpy.qos import QoSDurabilityPolicy as Durability
from rclpy.qos import QoSHistoryPolicy as History
from rclpy.qos import QoSLivelinessPolicy as Liveliness
from rclpy.qos import QoSProfile
from rclpy.qos import QoSReliabilityPolicy as Reliability
from rosbags.typesys import get_types_from_msg
from rosbags.typesys import get_typestore
from rosbags.typesys import Stores

from ros2_lite.api import ament
from ros2_lite.api import bag
from ros2_lite.api import domain
from ros2_lite.api import graph
from ros2_lite.api import interfaces
from ros2_lite.api import message
from tank_launch import processes
from ros2_lite.api import qos
from ros2_lite.api.rate import RateMeter

# ---------------------------------------------------------------- message types by name


@pytest.mark.parametrize('type_name, package, name', [
    ('std_msgs/msg/Float64', 'std_msgs', 'Float64'),
    ('std_msgs/Float64', 'std_msgs', 'Float64'),
    ('geometry_msgs/msg/PoseStamped', 'geometry_msgs', 'PoseStamped'),
    ('sensor_msgs/JointState', 'sensor_msgs', 'JointState'),
    ('rosgraph_msgs/msg/Clock', 'rosgraph_msgs', 'Clock'),
])
def test_get_message_resolves_any_installed_interface(type_name, package, name):
    cls = interfaces.get_message(type_name)
    assert cls.__name__ == name
    assert cls.__module__.split('.')[0] == package
    assert interfaces.type_name_of(cls()) == f'{package}/msg/{name}'


@pytest.mark.parametrize('type_name, exception, text', [
    ('Float64', ValueError, "expected 'package/msg/Message'"),
    ('std_msgs/srv/Empty', ValueError, "expected 'package/msg/Message'"),
    ('a/msg/b/c', ValueError, 'is invalid'),
    ('std_msgs//Float64', ValueError, 'is invalid'),
    ('no_such_pkg/msg/Foo', LookupError, "package 'no_such_pkg' has no messages"),
    ('std_msgs/msg/Nope', LookupError, "package 'std_msgs' has no message 'Nope'"),
])
def test_get_message_rejects_bad_names_with_one_line(type_name, exception, text):
    with pytest.raises(exception) as error:
        interfaces.get_message(type_name)
    assert text in str(error.value)
    assert '\n' not in str(error.value)


@pytest.mark.parametrize('type_name, sections', [
    ('std_msgs/msg/Float64', []),
    ('geometry_msgs/msg/PoseStamped', ['MSG: builtin_interfaces/Time', 'MSG: std_msgs/Header',
                                       'MSG: geometry_msgs/Pose', 'MSG: geometry_msgs/Point']),
    ('sensor_msgs/msg/JointState', ['MSG: std_msgs/Header']),
    ('rosgraph_msgs/msg/Clock', ['MSG: builtin_interfaces/Time']),
    ('sensor_msgs/msg/Imu', ['MSG: geometry_msgs/Quaternion', 'MSG: geometry_msgs/Vector3']),
])
def test_message_definition_matches_the_installed_type_hash(type_name, sections):
    encoding, text = interfaces.message_definition(type_name)
    assert encoding == 'ros2msg'
    for section in sections:
        assert section in text
    # Independent check: rosbags parses the text and hashes it; rosidl's hash must agree.
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(text, type_name))
    assert interfaces.type_hash(type_name).startswith('RIHS01_')
    assert store.hash_rihs01(type_name) == interfaces.type_hash(type_name)


# ---------------------------------------------------------------- YAML -> message

NOW_NS = 1_700_000_000_250_000_000


@pytest.mark.parametrize('type_name, text, expected', [
    ('std_msgs/msg/Float64', 'data: 1.5', {'data': 1.5}),
    ('std_msgs/msg/Float64', 'data: 2', {'data': 2.0}),
    ('std_msgs/msg/Float64', '', {'data': 0.0}),
    ('std_msgs/msg/String', '{data: 123}', {'data': '123'}),
    ('std_msgs/msg/Bool', 'data: true', {'data': True}),
    ('std_msgs/msg/UInt8', 'data: 255', {'data': 255}),
    ('std_msgs/msg/Int64', 'data: -9223372036854775808', {'data': -2**63}),
    ('geometry_msgs/msg/PoseStamped',
     '{header: {frame_id: map, stamp: {sec: 3, nanosec: 4}}, pose: {position: {x: 1}}}',
     {'header': {'stamp': {'sec': 3, 'nanosec': 4}, 'frame_id': 'map'},
      'pose': {'position': {'x': 1.0, 'y': 0.0, 'z': 0.0},
               'orientation': {'x': 0.0, 'y': 0.0, 'z': 0.0, 'w': 1.0}}}),
    ('std_msgs/msg/Header', '{stamp: 12.25}', {'stamp': {'sec': 12, 'nanosec': 250000000},
                                               'frame_id': ''}),
    ('std_msgs/msg/Header', '{stamp: now, frame_id: odom}',
     {'stamp': {'sec': 1_700_000_000, 'nanosec': 250_000_000}, 'frame_id': 'odom'}),
    ('geometry_msgs/msg/PointStamped', '{header: auto}',
     {'header': {'stamp': {'sec': 1_700_000_000, 'nanosec': 250_000_000}, 'frame_id': ''},
      'point': {'x': 0.0, 'y': 0.0, 'z': 0.0}}),
    ('sensor_msgs/msg/JointState', '{name: [a, b], position: [1, 2.5]}',
     {'name': ['a', 'b'], 'position': [1.0, 2.5], 'velocity': [], 'effort': []}),
    ('geometry_msgs/msg/Polygon', '{points: [{x: 1}, {x: 2, y: 3}]}',
     {'points': [{'x': 1.0, 'y': 0.0, 'z': 0.0}, {'x': 2.0, 'y': 3.0, 'z': 0.0}]}),
    ('std_msgs/msg/ByteMultiArray', '{data: [1, a]}',
     {'layout': {'dim': [], 'data_offset': 0}, 'data': ['\x01', 'a']}),
])
def test_set_message_fields_fills_nested_messages_and_arrays(type_name, text, expected):
    msg = message.set_message_fields(
        interfaces.get_message(type_name)(), message.parse_values(text), now_ns=NOW_NS)
    got = message.message_to_ordereddict(msg)
    for field, value in expected.items():
        assert _plain(got[field]) == value, field


def _plain(value):
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_plain(v) for v in value]
    return value


def test_fixed_size_array_is_set():
    msg = message.set_message_fields(
        interfaces.get_message('sensor_msgs/msg/Imu')(),
        {'orientation_covariance': list(range(9))})
    assert list(msg.orientation_covariance) == [float(i) for i in range(9)]


@pytest.mark.parametrize('type_name, text, error', [
    ('std_msgs/msg/Float64', '{dat: 1}', "'std_msgs/msg/Float64' has no field 'dat' "
                                         '(fields: data)'),
    ('std_msgs/msg/Float64', 'data: abc', "field 'data': expected a number, got 'abc'"),
    ('std_msgs/msg/Int8', 'data: 300', "field 'data': 300 is out of range for int8"),
    ('std_msgs/msg/UInt8', 'data: -1', "field 'data': -1 is out of range for uint8"),
    ('std_msgs/msg/Int32', 'data: 1.5', "field 'data': expected an integer"),
    ('std_msgs/msg/Bool', 'data: 1', "field 'data': expected true or false"),
    ('std_msgs/msg/String', 'data: [a]', "field 'data': expected a string"),
    ('sensor_msgs/msg/Imu', '{orientation_covariance: [1, 2]}',
     "field 'orientation_covariance': expected exactly 9 elements, got 2"),
    ('sensor_msgs/msg/JointState', '{position: 1.0}', "field 'position': expected a list"),
    ('geometry_msgs/msg/PoseStamped', '{pose: 3}', 'pose: expected a mapping'),
    ('geometry_msgs/msg/PoseStamped', '{pose: {position: {w: 1}}}',
     "'geometry_msgs/msg/Point' has no field 'pose.position.w'"),
    ('geometry_msgs/msg/Polygon', '{points: [{x: 1}, {q: 2}]}', "no field 'points[1].q'"),
])
def test_set_message_fields_reports_bad_values(type_name, text, error):
    with pytest.raises(message.MessageFieldError) as raised:
        message.set_message_fields(interfaces.get_message(type_name)(),
                                   message.parse_values(text))
    assert error in str(raised.value)
    assert '\n' not in str(raised.value)


@pytest.mark.parametrize('text, error', [
    ('{data: 1.5', "Malformed YAML values '{data: 1.5': expected ',' or '}'"),
    ('data: [1, 2', 'Malformed YAML values'),
    ('[1, 2]', 'The passed value needs to be a dictionary in YAML format'),
    ('3.0', 'The passed value needs to be a dictionary in YAML format'),
])
def test_parse_values_rejects_malformed_yaml_in_one_line(text, error):
    with pytest.raises(ValueError) as raised:
        message.parse_values(text)
    assert error in str(raised.value)
    assert '\n' not in str(raised.value)


# ---------------------------------------------------------------- message -> YAML / CSV


def test_message_to_yaml_is_ros2cli_block_yaml():
    msg = message.set_message_fields(
        interfaces.get_message('sensor_msgs/msg/JointState')(),
        {'header': {'frame_id': 'base', 'stamp': {'sec': 1, 'nanosec': 2}},
         'name': ['j1'], 'position': [0.5]})
    assert message.message_to_yaml(msg) == textwrap.dedent('''\
        header:
          stamp:
            sec: 1
            nanosec: 2
          frame_id: base
        name:
        - j1
        position:
        - 0.5
        velocity: []
        effort: []
        ''')
    assert message.message_to_csv(msg) == '1,2,base,j1,0.5'


@pytest.mark.parametrize('truncate_length, expected', [
    (None, [1.0, 2.0, 3.0, 4.0]),
    (2, [1.0, 2.0, '...']),
])
def test_message_to_ordereddict_truncates_long_arrays(truncate_length, expected):
    msg = interfaces.get_message('std_msgs/msg/Float64MultiArray')(data=[1.0, 2.0, 3.0, 4.0])
    assert message.message_to_ordereddict(msg, truncate_length)['data'] == expected


# ---------------------------------------------------------------- QoS

def _profile(reliability, durability, **kw):
    return QoSProfile(depth=kw.pop('depth', 10), reliability=reliability, durability=durability,
                      **kw)


@pytest.mark.parametrize('preset, keys, expected', [
    ('default', {}, (Reliability.RELIABLE, Durability.VOLATILE, History.KEEP_LAST, 10)),
    ('sensor_data', {}, (Reliability.BEST_EFFORT, Durability.VOLATILE, History.KEEP_LAST, 5)),
    ('default', {'durability': 'transient_local'},
     (Reliability.RELIABLE, Durability.TRANSIENT_LOCAL, History.KEEP_LAST, 10)),
    ('sensor_data', {'reliability': 'reliable', 'depth': 1},
     (Reliability.RELIABLE, Durability.VOLATILE, History.KEEP_LAST, 1)),
    ('default', {'durability': 'transient_local', 'depth': 0},
     (Reliability.RELIABLE, Durability.TRANSIENT_LOCAL, History.KEEP_LAST, 1)),
    ('default', {'history': 'keep_all'},
     (Reliability.RELIABLE, Durability.VOLATILE, History.KEEP_ALL, 10)),
])
def test_profile_from_short_keys(preset, keys, expected):
    profile = qos.profile_from_short_keys(preset, **keys)
    assert (profile.reliability, profile.durability, profile.history, profile.depth) == expected


def test_profile_from_short_keys_leaves_presets_untouched_and_rejects_unknown_names():
    qos.profile_from_short_keys('sensor_data', reliability='reliable')
    assert qos.profile_from_short_keys('sensor_data').reliability == Reliability.BEST_EFFORT
    with pytest.raises(ValueError, match="Unknown QoS"):
        qos.profile_from_short_keys('default', durability='sticky')


RE, BE = Reliability.RELIABLE, Reliability.BEST_EFFORT
TL, VO = Durability.TRANSIENT_LOCAL, Durability.VOLATILE


@pytest.mark.parametrize('offers, expected, warnings', [
    ([], (BE, VO), 0),                         # nothing offered: the base (sensor_data) stays
    ([(RE, VO)], (RE, VO), 0),
    ([(RE, TL)], (RE, TL), 0),                 # latched publisher: receive its latched sample
    ([(RE, TL), (RE, TL)], (RE, TL), 0),
    ([(BE, VO)], (BE, VO), 0),
    ([(RE, TL), (RE, VO)], (RE, VO), 1),       # mixed durability: volatile matches both
    ([(RE, VO), (BE, VO)], (BE, VO), 1),       # mixed reliability: best effort matches both
    ([(RE, TL), (BE, VO)], (BE, VO), 2),
])
def test_compatible_profile_matches_every_publisher(offers, expected, warnings):
    base = qos.profile_from_short_keys('sensor_data')
    profile, messages = qos.compatible_profile([_profile(*o) for o in offers], base)
    assert (profile.reliability, profile.durability) == expected
    assert len(messages) == warnings


def _qos_args(**overrides):
    args = dict(qos_profile='sensor_data', qos_depth=None, qos_history=None,
                qos_reliability=None, qos_durability=None)
    args.update(overrides)
    return argparse.Namespace(**args)


@pytest.mark.parametrize('args, offers, expected', [
    (_qos_args(), [(RE, TL)], (RE, TL)),
    (_qos_args(qos_durability='volatile'), [(RE, TL)], (RE, VO)),
    (_qos_args(qos_reliability='best_effort'), [(RE, TL)], (BE, TL)),
    # Latched samples only reach reliable readers: asked for transient_local, get reliable too.
    (_qos_args(qos_durability='transient_local'), [], (RE, TL)),
    (_qos_args(qos_durability='transient_local', qos_reliability='best_effort'), [], (BE, TL)),
])
def test_choose_qos_applies_explicit_options_on_top_of_adaptation(args, offers, expected):
    profile, _ = qos.choose_qos(args, [_profile(*o) for o in offers])
    assert (profile.reliability, profile.durability) == expected


@pytest.mark.parametrize('recorded, expected', [
    ([], (RE, VO, 10)),
    ([_profile(RE, TL, depth=0, history=History.UNKNOWN)], (RE, TL, 10)),
    ([_profile(BE, VO, depth=3)], (BE, VO, 3)),
])
def test_replay_profile(recorded, expected):
    profile = qos.replay_profile(recorded)
    assert (profile.reliability, profile.durability, profile.depth) == expected
    assert profile.history == History.KEEP_LAST


@pytest.mark.parametrize('profile', [
    QoSProfile(depth=10),
    QoSProfile(history=History.UNKNOWN, depth=0, reliability=RE, durability=TL,
               deadline=Infinite, lifespan=Infinite, liveliness=Liveliness.AUTOMATIC,
               liveliness_lease_duration=Infinite),
    QoSProfile(history=History.KEEP_ALL, depth=0, reliability=BE, durability=VO,
               deadline=Duration(seconds=1, nanoseconds=5), lifespan=Duration(seconds=2),
               liveliness=Liveliness.MANUAL_BY_TOPIC,
               liveliness_lease_duration=Duration(nanoseconds=7)),
])
def test_qos_round_trips_through_bag_metadata(profile):
    back = bag.qos_from_rosbags(bag.qos_to_rosbags(profile))
    for field in ('history', 'depth', 'reliability', 'durability', 'deadline', 'lifespan',
                  'liveliness', 'liveliness_lease_duration'):
        assert getattr(back, field) == getattr(profile, field), field


def test_infinite_durations_are_stored_like_rosbag2():
    stored = bag.qos_to_rosbags(QoSProfile(depth=1, deadline=Infinite))
    assert (stored.deadline.sec, stored.deadline.nsec) == (9223372036, 854775807)


# ---------------------------------------------------------------- hz statistics


def test_rate_meter_reports_once_a_second_with_ros2cli_format():
    meter = RateMeter(window_size=100)
    reports = []
    for i in range(31):  # 10 Hz for 3 s, one interval 0.2 s long
        meter.add(10**9 + i * 100_000_000 + (100_000_000 if i >= 20 else 0))
        stats = meter.report()
        if stats:
            reports.append(stats)
    assert [r.window for r in reports] == [11, 20, 30]  # at 2.1 s, 3.1 s and 4.1 s
    assert reports[0].rate == pytest.approx(10.0)
    assert reports[1].max_delta == pytest.approx(0.2)
    assert reports[0].format() == ('average rate: 10.000\n'
                                   '\tmin: 0.100s max: 0.100s std dev: 0.00000s window: 11')


def test_rate_meter_window_and_time_reset():
    meter = RateMeter(window_size=3)
    for t in (1, 2, 3, 4, 5, 6):
        meter.add(t * 10**9)
    assert meter.statistics().window == 3
    assert meter.add(10**9)            # time went backwards (bag loop): start again
    assert meter.statistics() is None
    assert not meter.add(0)            # sim time not started: ignored


# ---------------------------------------------------------------- ament


@pytest.fixture
def prefix(tmp_path):
    """A fake install prefix with one package and a few files under lib/<pkg>."""
    marker = tmp_path / 'share' / 'ament_index' / 'resource_index' / 'packages'
    marker.mkdir(parents=True)
    (marker / 'demo').touch()
    lib = tmp_path / 'lib' / 'demo'
    lib.mkdir(parents=True)
    scripts = {'py_node': '#!/usr/bin/env python3\n', 'tool.py': 'print(1)\n',
               'shell_tool': '#!/bin/sh\necho hi\n', 'not_executable': '#!/bin/sh\n'}
    for name, text in scripts.items():
        (lib / name).write_text(text)
        (lib / name).chmod(0o644 if name == 'not_executable' else 0o755)
    return str(tmp_path)


@pytest.mark.parametrize('package, executable, expected', [
    ('demo', 'py_node', 'lib/demo/py_node'),
    ('demo', 'shell_tool', 'lib/demo/shell_tool'),
    ('demo', 'not_executable', LookupError('No executable found')),
    ('demo', 'missing', LookupError('No executable found')),
    ('nope', 'py_node', LookupError("Package 'nope' not found")),
])
def test_resolve_executable(prefix, package, executable, expected, monkeypatch):
    monkeypatch.setenv('AMENT_PREFIX_PATH', os.pathsep.join([prefix, sys.prefix]))
    if isinstance(expected, Exception):
        with pytest.raises(LookupError) as error:
            ament.resolve_executable(package, executable)
        assert str(error.value) == str(expected)
    else:
        resolved = ament.resolve_executable(package, executable)
        assert resolved == os.path.join(prefix, expected)


@pytest.mark.parametrize('name, python', [
    ('py_node', True), ('tool.py', True), ('shell_tool', False)])
def test_command_for_runs_python_scripts_with_this_interpreter(prefix, name, python):
    path = os.path.join(prefix, 'lib', 'demo', name)
    assert ament.command_for(path) == ([sys.executable, path] if python else [path])


def test_the_venv_is_an_ament_prefix():
    """bootstrap.sh makes the venv an install prefix, as sourcing a ROS workspace would."""
    assert sys.prefix in os.environ['AMENT_PREFIX_PATH'].split(os.pathsep)
    assert ament.package_prefix('std_msgs') == sys.prefix


@pytest.mark.parametrize('base, domain_id, localhost_only, expected, absent', [
    # Fast DDS: the project's localhost profile, which the rmw uses under SYSTEM_DEFAULT
    ({}, 7, True, {'AMENT_PREFIX_PATH': sys.prefix, 'ROS_DOMAIN_ID': '7',
                   'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT', 'PYTHONUNBUFFERED': '1',
                   'FASTRTPS_DEFAULT_PROFILES_FILE': os.path.join(
                       sys.prefix, 'share', 'ros2_lite', 'fastdds_localhost.xml')}, []),
    # another rmw: its own LOCALHOST range
    ({'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'}, None, True,
     {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}, ['FASTRTPS_DEFAULT_PROFILES_FILE']),
    ({'AMENT_PREFIX_PATH': '/x'}, None, False, {'AMENT_PREFIX_PATH': '/x'},
     ['ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'FASTRTPS_DEFAULT_PROFILES_FILE']),
    # half of the bootstrap pair: the mark is dropped so that the child re-bootstraps
    ({'_ROS_WHEELS_BOOTSTRAP_COMPLETE': '1'}, None, True, {}, ['_ROS_WHEELS_BOOTSTRAP_COMPLETE']),
    ({'_ROS_WHEELS_BOOTSTRAP_COMPLETE': '1', 'LD_LIBRARY_PATH': '/l'}, None, True,
     {'_ROS_WHEELS_BOOTSTRAP_COMPLETE': '1', 'LD_LIBRARY_PATH': '/l'}, []),
])
def test_ros_environment(base, domain_id, localhost_only, expected, absent):
    env = ament.ros_environment(domain_id, localhost_only, base=base)
    for key, value in expected.items():
        assert env[key] == value, key
    for key in absent:
        assert key not in env, key
    assert base is not env


# ---------------------------------------------------------------- domain, processes, graph


def test_unique_domain_id_is_stable_and_not_shared_with_another_process():
    mine = domain.unique_domain_id()
    assert domain.FIRST_DOMAIN_ID <= mine <= domain.LAST_DOMAIN_ID
    assert domain.unique_domain_id() == mine
    other = subprocess.run(
        [sys.executable, '-c',
         'from ros2_lite.api.domain import unique_domain_id; print(unique_domain_id())'],
        capture_output=True, text=True, check=True, timeout=30)
    assert int(other.stdout) != mine


def test_another_domain_id_is_a_second_claimed_id():
    mine, second = domain.unique_domain_id(), domain.another_domain_id()
    assert second != mine and domain.another_domain_id() == second
    # Held against other processes too: neither is handed to a child as its first id.
    other = subprocess.run(
        [sys.executable, '-c',
         'from ros2_lite.api.domain import unique_domain_id; print(unique_domain_id())'],
        capture_output=True, text=True, check=True, timeout=30)
    assert int(other.stdout) not in (mine, second)


SLEEPER = textwrap.dedent('''\
    import signal, sys, time
    if sys.argv[1] == 'ignore':
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    else:
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(3))
    print('ready', flush=True)
    time.sleep(60)
    ''')


def _sleeper(tmp_path, mode, name='sleeper'):
    return processes.ManagedProcess(
        name, [sys.executable, '-c', SLEEPER, mode], ament.ros_environment(),
        log_path=tmp_path / f'{name}.log')


def test_managed_process_stops_with_sigterm_and_reports_the_exit_code(tmp_path):
    with _sleeper(tmp_path, 'exit3') as proc:
        assert proc.wait_for_output(r'^ready$', 30)
        assert proc.poll() is None
    assert proc.poll() == 3
    assert proc.stop() == 3  # stopping again is harmless


def test_managed_process_kills_after_the_deadline(tmp_path):
    proc = _sleeper(tmp_path, 'ignore').start()
    assert proc.wait_for_output(r'^ready$', 30)
    assert proc.stop(timeout_s=0.3) == -signal.SIGKILL


def test_stop_all_signals_every_process(tmp_path):
    procs = [_sleeper(tmp_path, 'exit3', f's{i}').start() for i in range(3)]
    never_started = _sleeper(tmp_path, 'exit3', 'idle')
    for proc in procs:
        assert proc.wait_for_output('ready', 30)
    assert processes.stop_all(procs + [never_started]) == [3, 3, 3, None]


def test_wait_for_returns_the_value_or_the_last_falsy_one():
    values = iter([0, None, 'found'])
    assert graph.wait_for(lambda: next(values), 5.0, poll_s=0.001) == 'found'
    start = time.monotonic()
    assert graph.wait_for(lambda: [], 0.05) == []
    assert time.monotonic() - start >= 0.05


@pytest.mark.parametrize('include_hidden, expected', [
    (False, ['/a', '/ns/b']),
    (True, ['/_ros2cli_1', '/a', '/ns/b']),
])
def test_fully_qualified_node_names(include_hidden, expected):
    pairs = [('b', '/ns'), ('a', '/'), ('_ros2cli_1', '/')]
    assert graph.fully_qualified_node_names(pairs, include_hidden) == expected


# ---------------------------------------------------------------- bag helpers


@pytest.mark.parametrize('options, expected', [
    ({'topics': ['/a']}, ['/a']),
    ({'all_topics': True}, ['/a', '/b', '/rosout']),
    ({'all_topics': True, 'include_hidden': True}, ['/_hidden', '/a', '/b', '/rosout']),
    ({'regex': '^/[ab]$'}, ['/a', '/b']),
    ({'all_topics': True, 'exclude_regex': 'rosout'}, ['/a', '/b']),
    ({'topics': ['/_hidden']}, ['/_hidden']),
])
def test_select_topics(options, expected):
    graph_topics = [(name, ['std_msgs/msg/String']) for name in
                    ('/_hidden', '/a', '/b', '/rosout')]
    assert [name for name, _ in bag.select_topics(graph_topics, **options)] == expected


def test_format_bag_info_is_rosbag2_layout(monkeypatch):
    monkeypatch.setenv('TZ', 'UTC')
    time.tzset()
    try:
        text = bag.format_bag_info({
            'storage_identifier': 'mcap', 'relative_file_paths': ['b.mcap'],
            'duration': {'nanoseconds': 2_500_000_000},
            'starting_time': {'nanoseconds_since_epoch': 1_700_000_000_050_000_000},
            'message_count': 3, 'ros_distro': 'rosbags',
            'topics_with_message_count': [
                {'message_count': 2, 'topic_metadata': {
                    'name': '/a', 'type': 'std_msgs/msg/String', 'serialization_format': 'cdr'}},
                {'message_count': 1, 'topic_metadata': {
                    'name': '/b', 'type': 'std_msgs/msg/Bool', 'serialization_format': 'cdr'}},
            ]}, size_bytes=2048)
    finally:
        monkeypatch.delenv('TZ')
        time.tzset()
    topic_line = 'Topic: {} | Type: {} | Count: {} | Serialization Format: cdr'.format
    assert text.split('\n') == [
        '',
        'Files:             b.mcap',
        'Bag size:          2.0 KiB',
        'Storage id:        mcap',
        'ROS Distro:        rosbags',
        'Duration:          2.500s',
        'Start:             Nov 14 2023 22:13:20.050 (1700000000.050)',
        'End:               Nov 14 2023 22:13:22.550 (1700000002.550)',
        'Messages:          3',
        'Topic information: ' + topic_line('/a', 'std_msgs/msg/String', 2),
        '                   ' + topic_line('/b', 'std_msgs/msg/Bool', 1),
    ]


def test_default_bag_name():
    from datetime import datetime
    assert bag.default_bag_name(datetime(2024, 5, 6, 7, 8, 9)) == 'rosbag2_2024_05_06-07_08_09'


@pytest.mark.parametrize('setup, error', [
    (lambda path: None, 'does not exist'),
    (lambda path: path.mkdir(), 'has no metadata.yaml'),
    (lambda path: (path.mkdir(), (path / 'metadata.yaml').write_text('a: [')), 'Malformed'),
])
def test_read_metadata_errors(tmp_path, setup, error):
    path = tmp_path / 'bag'
    setup(path)
    with pytest.raises(ValueError, match=error):
        bag.read_metadata(str(path))


def test_open_writer_refuses_existing_output_and_unknown_storage(tmp_path):
    with pytest.raises(ValueError, match='already exists'):
        bag.open_writer(str(tmp_path))
    with pytest.raises(ValueError, match="Unknown storage id 'csv'"):
        bag.open_writer(str(tmp_path / 'new'), 'csv')


# ---------------------------------------------------------------- echo: newest of the backlog

JOINED_NS = 1_000_000_000


def test_backlog_releases_only_its_newest_sample_when_a_live_one_arrives():
    from ros2_lite.api.backlog import NewestOfBacklog
    f = NewestOfBacklog(JOINED_NS)
    assert [f.add(k, JOINED_NS - 100 + k, 0.001 * k) for k in range(5)] == [[]] * 5
    assert f.add('live', JOINED_NS + 1, 0.01) == [4, 'live']
    assert f.add('next', JOINED_NS + 2, 0.02) == ['next']


def test_backlog_of_a_quiet_latched_topic_is_released_after_the_gap():
    from ros2_lite.api.backlog import NewestOfBacklog
    f = NewestOfBacklog(JOINED_NS, gap_s=0.3, max_hold_s=2.0)
    assert f.add('only', JOINED_NS - 5, 10.0) == []
    assert f.poll(10.29) == []
    assert f.poll(10.3) == ['only']
    assert f.poll(11.0) == [] and f.add('later', JOINED_NS + 9, 11.0) == ['later']


def test_backlog_is_released_after_max_hold_even_if_samples_keep_coming_old():
    """A publisher whose clock runs behind: its live samples look old; hold at most 2 s."""
    from ros2_lite.api.backlog import NewestOfBacklog
    f = NewestOfBacklog(JOINED_NS, gap_s=0.3, max_hold_s=2.0)
    shown = [f.add(k, 0, 0.1 * k) for k in range(25)]
    assert shown[:20] == [[]] * 20 and shown[20] == [20] and shown[21] == [21]


def test_no_backlog_passes_everything():
    from ros2_lite.api.backlog import NewestOfBacklog
    f = NewestOfBacklog(JOINED_NS)
    assert f.add('a', JOINED_NS + 1, 0.0) == ['a'] and f.add('b', JOINED_NS + 2, 0.1) == ['b']


# ---------------------------------------------------------------- param texts (ros2param)


@pytest.mark.parametrize('value, hide, text', [
    (3.0, False, 'Double value is: 3.0'), (3, False, 'Integer value is: 3'),
    ('realtime', False, 'String value is: realtime'), (True, False, 'Boolean value is: True'),
    ([1.0, 2.5], False, 'Double values are: [1.0, 2.5]'), ([1.0, 2.5], True, '[1.0, 2.5]'),
])
def test_param_get_lines_are_ros2clis(value, hide, text):
    from rclpy.parameter import Parameter
    from ros2_lite.api.param import format_get
    assert format_get(Parameter('x', value=value).get_parameter_value(), hide) == text


def test_param_dump_nests_by_dots_and_leaves_unset_out():
    import yaml
    from ros2_lite.api.param import dump_yaml
    text = dump_yaml('plant', ['a.b', 'a.c', 'speed', 'unset'], [1, 'x', 60.0, None])
    assert yaml.safe_load(text) == {'/plant': {'ros__parameters': {
        'a': {'b': 1, 'c': 'x'}, 'speed': 60.0}}}


def test_param_describe_block_is_ros2clis():
    from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, ParameterType
    from ros2_lite.api.param import format_descriptor
    d = ParameterDescriptor(name='speed', type=ParameterType.PARAMETER_DOUBLE,
                            description='Pace', additional_constraints='read-only',
                            floating_point_range=[FloatingPointRange(from_value=0.01,
                                                                     to_value=10.0)])
    assert format_descriptor(d).splitlines() == [
        'Parameter name: speed', '  Type: double', '  Description: Pace', '  Constraints:',
        '    Min value: 0.01', '    Max value: 10.0', '    Additional constraints: read-only']


# ---------------------------------------------------------------- interface show


def test_interface_show_is_the_installed_msg_text_with_nested_types_indented():
    msg_file = os.path.join(ament.package_share_directory('std_msgs'), 'msg',
                            'Float64MultiArray.msg')
    with open(msg_file) as f:
        own = [line.rstrip() for line in f.read().splitlines()]
    lines = interfaces.interface_lines('std_msgs/msg/Float64MultiArray')
    top = [line for line in lines if not line.startswith('\t')]
    assert top == own, 'the top-level lines are not the .msg file as installed'
    layout = next(i for i, line in enumerate(lines) if line.startswith('MultiArrayLayout'))
    assert lines[layout + 1].startswith('\t'), 'MultiArrayLayout is not nested under layout'
    assert '\t\tstring label' in lines, 'MultiArrayDimension is not nested two levels deep'


def test_interface_show_without_comments_strips_comments_and_blank_lines():
    lines = interfaces.interface_lines('diagnostic_msgs/msg/DiagnosticArray', comments=False)
    assert lines[:2] == ['std_msgs/Header header', '\tbuiltin_interfaces/Time stamp']
    assert 'DiagnosticStatus[] status' in lines and '' not in lines
    with pytest.raises(LookupError):
        interfaces.interface_lines('std_msgs/msg/NoSuchMessage')


@pytest.mark.parametrize('profile, expected_s', [
    ('fastdds_localhost.xml', 0.5),     # the project's: announces every 0.5 s
    ('fastdds_udp.xml', 3.0),           # sets no period: Fast DDS's default
    (None, 3.0),                        # no profile at all
    ('missing.xml', 3.0),               # a path that does not exist
])
def test_graph_verbs_wait_for_the_announcement_period_of_the_profile(profile, expected_s):
    from ros2_lite.api.graph import announcement_period_s, discovery_min_s, DISCOVERY_MARGIN_S
    share = ament.package_share_directory('ros2_lite')
    env = {} if profile is None else {
        'FASTRTPS_DEFAULT_PROFILES_FILE': os.path.join(share, profile)}
    assert announcement_period_s(env) == pytest.approx(expected_s, abs=1e-9)
    assert discovery_min_s(env) == pytest.approx(expected_s + DISCOVERY_MARGIN_S, abs=1e-9)
