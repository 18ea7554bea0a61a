"""The deployment loader (tank_launch.deployment): schema, errors, processes, environment.

Pure: no process is started. The shipped deploy/ files are loaded and turned into each host's
processes; invalid files fail with the key that is wrong; the discovery settings become the
environment variables Fast DDS and the rmw read.
"""
import argparse

import pytest
import yaml

from ros2_lite.api.ament import FASTDDS_PROFILES_FILE
from system_helpers import ROOT
from tank_launch.deployment import (DeploymentError, discovery_environment, load_deployment,
                                    parse_deployment, SERVER_PROCESS)
from tank_launch.line import line_deployment, line_run
from tank_msgs_py.contract import Structure
from tank_plant.model import LineParams

DEPLOY = ROOT / 'deploy'
FILES = sorted(p.name for p in DEPLOY.glob('*.yaml'))


def resolve(package, executable):
    return [f'/prefix/lib/{package}/{executable}']


def minimal(**top):
    data = {'hosts': [{'name': 'a', 'nodes': [
        {'name': 'plant', 'package': 'tank_plant', 'executable': 'plant_node'}]}]}
    data.update(top)
    return data


def test_the_shipped_examples_are_there():
    assert {'one_host.yaml', 'two_hosts.yaml', 'three_hosts.yaml',
            'discovery_server.yaml'} <= set(FILES)


@pytest.mark.parametrize('name', FILES)
def test_every_shipped_file_loads_and_gives_each_host_its_nodes(name):
    deployment = load_deployment(DEPLOY / name)
    assert sum(h.coordinator for h in deployment.hosts) == 1
    seen = []
    for host in deployment.hosts:
        processes = deployment.host_processes(host.name, resolve, base_env={})
        names = [p.name for p in processes]
        server = [SERVER_PROCESS] if deployment.discovery.server_host == host.name else []
        assert names == server + [n.name for n in host.nodes], name
        for spec, node in zip(processes[len(server):], host.nodes):
            assert spec.cmd[0] == f'/prefix/lib/{node.package}/{node.executable}'
            assert spec.cmd[1] == '--ros-args'
            assert ['-r', f'__node:={node.name}'] == spec.cmd[spec.cmd.index('-r'):][:2]
            # The file's common parameters reach every node.
            assert '-p' in spec.cmd and f'n_tanks:={node.parameters["n_tanks"]}' in spec.cmd
        seen += names
    assert len(seen) == len(set(seen)), f'{name}: a process on two hosts'


def test_one_host_example_is_what_run_system_runs():
    """deploy/one_host.yaml has the nodes and parameters run_system.py gives the same run."""
    args = argparse.Namespace(tanks=3, realtime=False, speed=1.0, duration=60.0,
                              lockstep_timeout=10.0, mpc_param=[], no_respawn=False,
                              respawn_delay=0.5, max_restarts=5)
    built = line_deployment(Structure('src_tracking'), args, LineParams(), 'q3_plug', 10.0,
                            None)
    shipped = load_deployment(DEPLOY / 'one_host.yaml')
    assert [n.name for n in built.nodes] == [n.name for n in shipped.nodes]
    for a, b in zip(built.nodes, shipped.nodes):
        assert (a.package, a.executable) == (b.package, b.executable)
        # The file leaves the line's geometry and the plant's speed at their defaults;
        # run_system.py spells them out. Every value the file gives is run_system's.
        assert {k: a.parameters[k] for k in b.parameters} == b.parameters, a.name
        assert set(a.parameters) - set(b.parameters) <= {
            'areas_m2', 'heights_m', 'model_areas_m2', 'q_max_kg_min', 'speed'}, a.name
        assert LineParams.from_parameters(a.parameters) == LineParams.from_parameters(
            dict(b.parameters, **{k: v for k, v in LineParams().parameters().items()
                                  if k not in b.parameters})), a.name
    assert built.node('plant').parameters['speed'] == 1.0
    assert built.respawn == shipped.respawn
    line = line_run(shipped)
    assert (line.structure, line.scenario.name, line.steps, line.realtime) == (
        'src_tracking', 'q3_plug', 360, False)


def test_plc_example_is_what_run_system_runs_against_a_plc():
    """deploy/plc.yaml has the nodes and parameters of run_system.py --plant (issue 18)."""
    args = argparse.Namespace(tanks=3, realtime=True, speed=60.0, duration=60.0,
                              lockstep_timeout=10.0, mpc_param=[], no_respawn=False,
                              respawn_delay=0.5, max_restarts=5,
                              plant='opc.tcp://127.0.0.1:4840', plant_pki='out/plc_client_pki')
    built = line_deployment(Structure('src_tracking'), args, LineParams(), 'q3_plug', 10.0,
                            None)
    shipped = load_deployment(DEPLOY / 'plc.yaml')
    assert [n.name for n in built.nodes] == [n.name for n in shipped.nodes]
    for a, b in zip(built.nodes, shipped.nodes):
        assert {k: a.parameters[k] for k in b.parameters} == b.parameters, a.name
        assert set(a.parameters) - set(b.parameters) <= {
            'areas_m2', 'heights_m', 'model_areas_m2', 'q_max_kg_min'}, a.name
    assert shipped.node('plant').parameters['backend'] == 'opcua'
    assert line_run(shipped).realtime


@pytest.mark.parametrize('edit, where', [
    (lambda d: d.update(hosts=[]), 'hosts: expected a non-empty list'),
    (lambda d: d.update(colour='red'), 'unknown key(s) colour'),
    (lambda d: d['hosts'][0]['nodes'][0].pop('package'), 'hosts[0].nodes[0]: missing key(s) '
                                                         'package'),
    (lambda d: d['hosts'][0]['nodes'][0].update(name='9plant'), 'hosts[0].nodes[0].name'),
    (lambda d: d['hosts'][0]['nodes'][0].update(parameters={'dt_s': float('nan')}),
     'hosts[0].nodes[0].parameters.dt_s: expected a finite scalar'),
    (lambda d: d['hosts'][0]['nodes'][0].update(parameters={'areas_m2': [1.0, 'x']}),
     'list of one type'),
    (lambda d: d['hosts'].append(dict(d['hosts'][0])), "host 'a' appears twice"),
    (lambda d: d['hosts'].append({'name': 'b', 'nodes': [dict(d['hosts'][0]['nodes'][0])]}),
     "node 'plant' appears twice"),
    (lambda d: d['hosts'].append({'name': 'b', 'nodes': []}), 'coordinator: true'),
    (lambda d: d['hosts'][0].update(address='10.0.0.300'), 'hosts[0].address: expected an '
                                                           'IPv4 address'),
    (lambda d: d.update(discovery={'range': 'lan'}), 'discovery.range: expected one of'),
    (lambda d: d.update(discovery={'domain_id': 233}), 'discovery.domain_id: expected an '
                                                       'integer in 0..232'),
    (lambda d: d.update(discovery={'range': 'localhost', 'static_peers': ['10.0.0.2']}),
     'static_peers: needs range subnet'),
    (lambda d: d.update(discovery={'server': {'host': 'nowhere'}}), "no host 'nowhere'"),
    (lambda d: d.update(discovery={'server': {'host': 'a'}}), 'give it an address'),
    (lambda d: d.update(respawn={'restart': 'sometimes'}), 'respawn: restart must be one of'),
    (lambda d: d['hosts'][0]['nodes'][0].update(watched='no'), 'hosts[0].nodes[0].watched: '
                                                               'expected true or false'),
])
def test_an_invalid_file_names_the_key(edit, where):
    data = minimal()
    edit(data)
    with pytest.raises(DeploymentError) as error:
        parse_deployment(data)
    assert where in str(error.value)


def test_a_file_that_is_no_yaml_or_missing_says_which(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('hosts: [\n')
    with pytest.raises(DeploymentError, match='bad.yaml: not YAML'):
        load_deployment(bad)
    with pytest.raises(DeploymentError, match='missing.yaml'):
        load_deployment(tmp_path / 'missing.yaml')


def test_node_parameters_override_the_common_ones():
    data = minimal(parameters={'n_tanks': 3, 'dt_s': 10.0})
    data['hosts'][0]['nodes'][0]['parameters'] = {'dt_s': 5.0}
    node = parse_deployment(data).nodes[0]
    assert node.parameters == {'n_tanks': 3, 'dt_s': 5.0}


STALE = {'ROS_DOMAIN_ID': '9', 'ROS_STATIC_PEERS': '1.2.3.4', 'ROS_DISCOVERY_SERVER': 'x:1',
         'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', FASTDDS_PROFILES_FILE: '/elsewhere.xml'}


def environment(discovery):
    return discovery_environment(parse_deployment(minimal(**{
        'discovery': discovery})).discovery, base=dict(STALE))


def test_localhost_discovery_is_the_loopback_profile():
    env = environment({'domain_id': 12})
    assert env['ROS_DOMAIN_ID'] == '12'
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SYSTEM_DEFAULT'
    assert env[FASTDDS_PROFILES_FILE].endswith('fastdds_localhost.xml')
    assert 'ROS_STATIC_PEERS' not in env and 'ROS_DISCOVERY_SERVER' not in env


def test_subnet_discovery_with_static_peers_and_no_inherited_server():
    env = environment({'range': 'subnet', 'static_peers': ['10.0.0.2', '10.0.0.3']})
    assert env['ROS_DOMAIN_ID'] == '9', 'no domain in the file: the environment keeps its own'
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'
    assert env['ROS_STATIC_PEERS'] == '10.0.0.2;10.0.0.3'
    assert env[FASTDDS_PROFILES_FILE].endswith('fastdds_udp.xml')
    assert 'ROS_DISCOVERY_SERVER' not in env


def test_discovery_server_environment_and_process():
    data = minimal(discovery={'server': {'host': 'a', 'port': 11900}})
    data['hosts'][0]['address'] = '10.1.0.1'
    deployment = parse_deployment(data)
    server, plant = deployment.host_processes('a', resolve, base_env=dict(STALE),
                                              server_executable='/venv/bin/fds')
    assert plant.env['ROS_DISCOVERY_SERVER'] == '10.1.0.1:11900'
    assert plant.env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'
    assert 'ROS_STATIC_PEERS' not in plant.env
    assert server.cmd == ['/venv/bin/fds', '-i', '0', '-l', '10.1.0.1', '-p', '11900']
    assert server.env['LD_LIBRARY_PATH'].split(':')[0].endswith('/lib')
    assert not {'ROS_DISCOVERY_SERVER', FASTDDS_PROFILES_FILE} & set(server.env)


def test_the_schema_in_the_docstring_is_a_valid_file():
    """The module docstring's example is itself a valid deployment (kept true)."""
    import tank_launch.deployment as module
    text = module.__doc__.split('Schema')[1].split('::\n')[1].split('\nExactly one')[0]
    deployment = parse_deployment(yaml.safe_load(text))
    assert deployment.discovery.server_locator == '10.77.0.1:11811'
