"""Operating a running line with the installed ``ros2``: echo shows now, params, the graph.

Every verb runs as a subprocess of ``.venv/bin/ros2`` against real nodes in this test
process's own ROS domain (localhost). Nodes are started as `ros2 run` starts them and stopped
with SIGTERM by PID. Nothing waits a fixed time, and each graph verb is run *once*: its own
wait for the settled graph is what is tested, so a retry loop would hide the defect.

Truth: the values in the parameter files and the nodes' tables (``PARAMETERS``), the read-only
reason of the table (``param_table.fixed_reason``), SIMC for the retune, the publishers the
topic contract names for each topic, and the samples the test itself published.
"""
import math
from pathlib import Path
import re
import subprocess
import time

import pytest
import yaml

from ros2_lite.api.ament import package_share_directory
from ros2_lite.api.domain import unique_domain_id
from ros2_lite.api.graph import UNKNOWN_NODE_NAME
from tank_launch.processes import stop_all
from cli_helpers import ROS2, ros2 as cli_ros2
from system_helpers import env, node_process
from tank_msgs_py import codec, contract
from tank_msgs_py.param_table import find, fixed_reason
from tank_plant.plant_node import PARAMETERS as PLANT_PARAMETERS

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group('test_ros2_lite_live')]

START_S = 30.0      # a node's start line (rclpy import and discovery under load)
N_SAMPLES = 40      # retained samples the echo test publishes


def ros2(*args, timeout=90.0) -> subprocess.CompletedProcess:
    """Run ``ros2 args...`` once in the test's domain and return its result."""
    return cli_ros2(env(), *args, timeout=timeout)


def config_file(structure: str) -> str:
    """The installed parameter file of ``structure`` (share/tank_plant/config/)."""
    path = Path(package_share_directory('tank_plant')) / 'config' / f'{structure}.yaml'
    assert path.is_file(), f'{path} is not installed (run scripts/bootstrap.sh)'
    return str(path)


def started(proc, pattern):
    assert proc.wait_for_output(pattern, START_S), f'{proc!r} never printed {pattern!r}:\n' \
                                                   f'{proc.output()}'


# ---------------------------------------------------------------- echo shows now


@pytest.fixture
def retained_levels():
    """A publisher of /tank_line/levels with the contract's QoS that retains N_SAMPLES."""
    import rclpy
    from rclpy.context import Context
    from std_msgs.msg import Float64MultiArray

    from tank_msgs_py.ros_messages import array_msg
    from tank_msgs_py.ros_qos import topic_qos

    context = Context()
    rclpy.init(context=context, domain_id=unique_domain_id())
    node = rclpy.create_node('levels_history', context=context)
    try:
        publisher = node.create_publisher(Float64MultiArray, contract.LEVELS,
                                          topic_qos(contract.LEVELS))
        stamps = [10.0 * k for k in range(N_SAMPLES)]
        for t_s in stamps:
            publisher.publish(array_msg(codec.pack_levels(t_s, [4.0, 4.0, 4.0]),
                                        contract.levels_fields(3)))
        yield stamps
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def _echoed_stamps(result):
    assert result.returncode == 0, result.stderr
    return [yaml.safe_load(doc)['data'][0] for doc in result.stdout.split('---')
            if doc.strip()]


def test_echo_once_of_a_latched_stream_shows_the_newest_sample(retained_levels):
    result = ros2('topic', 'echo', '--once', contract.LEVELS, '--spin-time', '20')
    assert _echoed_stamps(result) == [retained_levels[-1]], \
        'echo --once printed a retained sample from the past, not the newest'


def test_echo_backlog_shows_the_retained_samples_oldest_first(retained_levels):
    result = ros2('topic', 'echo', '--once', '--backlog', contract.LEVELS, '--spin-time', '20')
    assert _echoed_stamps(result) == [retained_levels[0]]


# ---------------------------------------------------------------- parameters


#: The container of the composed nodes (tank_launch.composition), as ros2 run starts it.
CONTAINER = 'line_container'


@pytest.fixture(params=['separate', 'composed'])
def plant(request, tmp_path):
    """A real-time plant started with the src_bias parameter file (speed 60 there): a
    process of its own, or held by a container (the same node and parameters)."""
    common = ['--params-file', config_file('src_bias')]
    proc = node_process('plant', 'tank_plant', 'plant_node', {}, tmp_path, extra=common) \
        if request.param == 'separate' else node_process(
            CONTAINER, 'tank_launch', 'line_container', {}, tmp_path,
            extra=['-p', 'nodes:=[plant]'] + common)
    with proc:
        started(proc, r'plant: 3 tanks')
        yield proc


def _file_values(path, node):
    sections = yaml.safe_load(Path(path).read_text())
    values = dict(sections['/**']['ros__parameters'])
    values.update(sections[node]['ros__parameters'])
    return values


def test_params_file_values_read_back_with_param_get(plant):
    for name, value in _file_values(config_file('src_bias'), 'plant').items():
        result = ros2('param', 'get', '/plant', name, '--hide-type')
        assert result.returncode == 0, result.stderr
        assert yaml.safe_load(result.stdout) == value, name
    typed = ros2('param', 'get', '/plant', 'speed')
    assert typed.stdout == 'Double value is: 60.0\n'
    unset = ros2('param', 'get', '/plant', 'areas_m2')
    assert (unset.returncode, unset.stderr.strip()) == (1, 'Parameter not set')


def test_param_list_and_describe_follow_the_table(plant):
    listed = ros2('param', 'list', '/plant')
    assert listed.returncode == 0, listed.stderr
    names = [line.strip() for line in listed.stdout.splitlines()]
    assert names == sorted(names)
    assert {p.name for p in PLANT_PARAMETERS} <= set(names)
    typed = ros2('param', 'list', '/plant', '--param-type', '--filter', '(speed|mode)$')
    assert typed.stdout.splitlines() == ['  mode (type: string)', '  speed (type: double)']
    described = ros2('param', 'describe', '/plant', 'speed', 'n_tanks')
    assert described.returncode == 0, described.stderr
    speed, n_tanks = find(PLANT_PARAMETERS, 'speed'), find(PLANT_PARAMETERS, 'n_tanks')
    assert described.stdout.splitlines() == [
        'Parameter name: speed', '  Type: double', f'  Description: {speed.description}',
        '  Constraints:', f'    Min value: {speed.range[0]}', f'    Max value: {speed.range[1]}',
        'Parameter name: n_tanks', '  Type: integer', f'  Description: {n_tanks.description}',
        '  Constraints:', '    Min value: 1', f'    Max value: {n_tanks.range[1]}',
        '    Additional constraints: read-only while the node runs']


def test_param_set_applies_speed_and_refuses_what_makes_no_sense(plant):
    ok = ros2('param', 'set', '/plant', 'speed', '120.0')
    assert (ok.returncode, ok.stdout) == (0, 'Set parameter successful\n'), ok.stderr
    assert ros2('param', 'get', '/plant', 'speed').stdout == 'Double value is: 120.0\n'
    # Applied, as data: the plant republishes its pace (latched) with the new speed.
    deadline = time.monotonic() + START_S
    while True:
        echoed = ros2('topic', 'echo', '--once', contract.PACE)
        if echoed.returncode == 0 and (yaml.safe_load(echoed.stdout.split('---')[0]) or {}).get(
                'data') == [10.0, 120.0]:
            break
        assert time.monotonic() < deadline, f'pace not at x120: {echoed.stdout}{echoed.stderr}'
    refused = ros2('param', 'set', '/plant', 'n_tanks', '4')
    assert refused.returncode == 1
    assert refused.stderr == ('Setting parameter failed: '
                              f'{fixed_reason(find(PLANT_PARAMETERS, "n_tanks"))}\n')
    assert ros2('param', 'get', '/plant', 'n_tanks').stdout == 'Integer value is: 3\n'
    out_of_range = ros2('param', 'set', '/plant', 'speed', '0.0')
    assert out_of_range.returncode == 1
    assert out_of_range.stderr.startswith('Setting parameter failed: Parameter speed out of '
                                          'range'), out_of_range.stderr
    missing = ros2('param', 'get', '/no_such_node', 'speed', '--timeout', '1')
    assert (missing.returncode, missing.stderr) == (1, 'Node not found\n')


def test_dump_as_params_file_starts_a_node_with_the_same_values(plant, tmp_path):
    assert ros2('param', 'set', '/plant', 'command_timeout_samples', '7').returncode == 0
    first = ros2('param', 'dump', '/plant')
    assert first.returncode == 0, first.stderr
    dumped = yaml.safe_load(first.stdout)['/plant']['ros__parameters']
    assert (dumped['command_timeout_samples'], dumped['speed'], dumped['mode']) == \
        (7, 60.0, 'realtime')
    dump_file = tmp_path / 'plant_dump.yaml'
    dump_file.write_text(first.stdout)
    # Loaded onto the running node: unchanged read-only values are no change, so accepted.
    loaded = ros2('param', 'load', '/plant', str(dump_file))
    for name in dumped:
        if name != 'start_type_description_service':   # rclpy's own read-only parameter
            assert f'Set parameter {name} successful' in loaded.stdout.splitlines(), \
                loaded.stderr
    plant.stop()
    again = node_process('plant_again', 'tank_plant', 'plant_node', {}, tmp_path,
                         extra=['--params-file', str(dump_file)])
    with again:
        started(again, r'plant: 3 tanks')
        second = ros2('param', 'dump', '/plant')
    assert second.returncode == 0, second.stderr
    assert yaml.safe_load(second.stdout) == yaml.safe_load(first.stdout)


def test_station_retune_over_ros_is_simc(tmp_path):
    proc = node_process('src_tank_1', 'tank_src_controllers', 'src_node', {}, tmp_path,
                        extra=['-r', '__node:=src_tank_1', '--params-file',
                               config_file('src_tracking')])
    with proc:
        started(proc, r'station of tank 1/3( \([^)]*\))?: src_tracking')
        result = ros2('param', 'set', '/src_tank_1', 'tau_c_min', '6.0')
        assert (result.returncode, result.stdout) == (0, 'Set parameter successful\n'), \
            result.stderr
        # In force, as data: the station's heartbeat carries the tuning it runs with.
        deadline = time.monotonic() + START_S
        while (tuning := beat_values(ros2('topic', 'echo', '--once', contract.DIAGNOSTICS),
                                     'src_tank_1')).get('tau_c_min') != '6.0':
            assert time.monotonic() < deadline, f'tau_c not 6 min in the heartbeat: {tuning}'
    area = math.pi * 4.0 ** 2
    assert float(tuning['kc_kg_min_per_m']) == pytest.approx(-1000.0 * area / 6.0, rel=1e-12)
    assert float(tuning['tau_i_min']) == pytest.approx(24.0, rel=1e-12)


def beat_values(echoed: subprocess.CompletedProcess, node: str) -> dict:
    """The values of ``node``'s status in one echoed /diagnostics message ({} if not there)."""
    if echoed.returncode != 0:
        return {}
    message = yaml.safe_load(echoed.stdout.split('---')[0]) or {}
    for status in message.get('status') or []:
        if status.get('name') == node:
            return {kv['key']: kv['value'] for kv in status.get('values') or []}
    return {}


# ---------------------------------------------------------------- the settled graph

STATIONS = ['src_tank_1', 'src_tank_2', 'src_tank_3']
LINE_NODES = ['plant', 'supervisor'] + STATIONS


def contract_publishers(topic: contract.Topic, name: str) -> list[str]:
    """The running nodes that publish ``name`` by the contract's 'publishers' column."""
    who = topic.publishers
    if who == 'every node':
        return sorted(LINE_NODES)
    if who == 'active stations or mpc':   # no MPC in this line: every station publishes
        return sorted(STATIONS)
    if who == 'station i':
        tank = re.search(r'tank_(\d+)/', name).group(1)
        return [f'src_tank_{tank}']
    return [who] if who in LINE_NODES else []


def contract_topics() -> dict[str, contract.Topic]:
    """Every topic of the 3-tank line, the demand pattern expanded."""
    topics = {}
    for topic in contract.TOPICS:
        if topic.name == contract.TANK_DEMAND_PATTERN:
            topics.update({contract.tank_topic(i): topic for i in (1, 2, 3)})
        else:
            topics[topic.name] = topic
    return topics


def _endpoint_nodes(info_text: str) -> tuple[list[str], list[str]]:
    """Node names of the publishers and of the subscriptions in `topic info -v` output."""
    publishers_part, _, subscriptions_part = info_text.partition('Subscription count:')
    return (sorted(re.findall(r'^Node name: (.+)$', publishers_part, re.M)),
            sorted(re.findall(r'^Node name: (.+)$', subscriptions_part, re.M)))


@pytest.fixture(scope='module', params=['separate', 'composed'])
def line(request, tmp_path_factory):
    """Plant, supervisor and three stations in real time (x60), from the src_bias file: each
    in a process of its own, or (composed) the supervisor and the stations in one container.
    The nodes it runs are its value (the composed line's container is a node too)."""
    log_dir = tmp_path_factory.mktemp('line')
    common = ['--params-file', config_file('src_bias')]
    procs = [node_process('plant', 'tank_plant', 'plant_node', {}, log_dir, extra=common)]
    patterns = [r'plant: 3 tanks']
    nodes = list(LINE_NODES)
    if request.param == 'composed':
        held = ['supervisor'] + STATIONS
        procs.append(node_process(CONTAINER, 'tank_launch', 'line_container', {}, log_dir,
                                  extra=['-p', f"nodes:=[{', '.join(held)}]"] + common))
        patterns.append(rf"holds {', '.join(held)}")
        nodes.append(CONTAINER)
    else:
        procs.append(node_process('supervisor', 'tank_supervisor', 'supervisor_node', {},
                                  log_dir, extra=common))
        procs += [node_process(name, 'tank_src_controllers', 'src_node', {}, log_dir,
                               extra=['-r', f'__node:={name}'] + common) for name in STATIONS]
        patterns += [r'supervisor: structure'] + [rf'station of tank {i}/3' for i in (1, 2, 3)]
    try:
        for proc in procs:
            proc.start()
        for proc, pattern in zip(procs, patterns):
            started(proc, pattern)
        yield nodes
    finally:
        stop_all(procs)


def test_node_list_shows_every_running_node(line):
    result = ros2('node', 'list')
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines() == sorted('/' + name for name in line)


# One topic per kind of publisher in the contract (each call takes the ~2 s of settling
# with the project's profile).
INFO_TOPICS = [contract.LEVELS, contract.CONDITIONS, contract.FLOW_SETPOINTS,
               contract.tank_topic(2), contract.DIAGNOSTICS]


def test_topic_info_counts_every_endpoint_with_its_node(line):
    topics = contract_topics()
    for name in INFO_TOPICS:
        expected = contract_publishers(topics[name], name)
        assert expected, name
        result = ros2('topic', 'info', '-v', name)
        assert result.returncode == 0, (name, result.stderr)
        publishers, subscriptions = _endpoint_nodes(result.stdout)
        assert f'Publisher count: {len(expected)}' in result.stdout, (name, result.stdout)
        assert publishers == expected, (name, result.stdout)
        assert UNKNOWN_NODE_NAME not in result.stdout, (name, result.stdout)
        assert f'Subscription count: {len(subscriptions)}' in result.stdout, name
    levels = _endpoint_nodes(ros2('topic', 'info', '-v', contract.LEVELS).stdout)[1]
    assert levels == sorted(['supervisor'] + STATIONS), 'subscriptions of the levels'


def test_node_info_lists_what_the_contract_says_the_node_does(line):
    result = ros2('node', 'info', '/plant')
    assert result.returncode == 0, result.stderr
    sections = dict(re.findall(r'^  (\w[\w ]*):\n((?:    .*\n|\n)*)', result.stdout, re.M))
    published = {line.strip().split(':')[0] for line in sections['Publishers'].splitlines()
                 if line.strip()}
    for name, topic in contract_topics().items():
        if 'plant' in contract_publishers(topic, name):
            assert name in published, (name, result.stdout)
    subscribed = {line.strip().split(':')[0] for line in sections['Subscribers'].splitlines()
                  if line.strip()}
    assert subscribed == {name for name, topic in contract_topics().items()
                          if 'plant' in topic.subscribers.split(', ')}, result.stdout
    assert '    /plant/set_parameters: rcl_interfaces/srv/SetParameters' in \
        sections['Service Servers']


def test_topic_type_and_find_follow_the_contract(line):
    for name in (contract.LEVELS, contract.STRUCTURE, contract.DIAGNOSTICS):
        result = ros2('topic', 'type', name)
        assert (result.returncode, result.stdout) == \
            (0, contract_topics()[name].type + '\n'), name
    found = ros2('topic', 'find', contract.STRING)
    assert found.returncode == 0, found.stderr
    assert set(found.stdout.splitlines()) >= {contract.STRUCTURE, contract.EVENTS}
    assert ros2('topic', 'type', '/no/such/topic', '--spin-time', '2').returncode == 1


def test_param_list_of_every_node_heads_each_with_its_name(line):
    result = ros2('param', 'list', '--filter', '(n_tanks|tau_c_min)$')
    assert result.returncode == 0, result.stderr
    expected = []
    for name in sorted(LINE_NODES):
        expected += [f'/{name}:', '  n_tanks'] + (['  tau_c_min'] if name in STATIONS else [])
    # A container's own node declares only what it holds (nodes), so the filter shows none.
    assert result.stdout.splitlines() == expected


@pytest.mark.parametrize('type_name', [
    contract.FLOAT64_MULTI_ARRAY, contract.FLOAT64, contract.STRING, contract.EMPTY,
    contract.DIAGNOSTIC_ARRAY, contract.CLOCK, 'rcl_interfaces/msg/Log'])
def test_interface_show_of_the_types_the_system_uses(type_name):
    package, _, name = type_name.split('/')
    msg_file = Path(package_share_directory(package)) / 'msg' / f'{name}.msg'
    own = [line.rstrip() for line in msg_file.read_text().splitlines()]
    result = ros2('interface', 'show', type_name)
    assert result.returncode == 0, result.stderr
    shown = result.stdout.splitlines()
    assert [line for line in shown if not line.startswith('\t')] == own, type_name
    piped = subprocess.run([ROS2, 'interface', 'show', '-'], input=type_name + '\n', env=env(),
                           capture_output=True, text=True, timeout=60)
    assert piped.stdout == result.stdout
