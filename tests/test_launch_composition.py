"""Composition as data (tank_launch.composition) and containers in deployments (pure).

No process is started: what a container's ``nodes`` entries resolve to, the arguments a
deployment gives a container process, and the errors of a file that composes what it cannot.
The composed line over DDS is tested in test_system_composition.py.
"""
import argparse
import re

import pytest

from ros2_lite.api.ament import ros_args
from tank_launch.composition import (COMPOSABLE, Composed, CompositionError,
                                     container_arguments, parse_entries, parse_entry)
from tank_launch.deployment import DeploymentError, NodeSpec, parse_deployment
from tank_launch.line import LINE_CONTAINER, line_deployment, STANDBY_CONTAINER
from tank_msgs_py import contract
from tank_msgs_py.contract import Structure
from tank_plant.model import LineParams


@pytest.mark.parametrize('text, expected', [
    ('plant', Composed('plant', 'tank_plant', 'plant_node')),
    ('supervisor', Composed('supervisor', 'tank_supervisor', 'supervisor_node')),
    (contract.ALARMS_NODE, Composed(contract.ALARMS_NODE, 'tank_alarms', 'alarm_node')),
    (contract.station_name(12), Composed('src_tank_12', 'tank_src_controllers', 'src_node',
                                         (('tank', 12), ('role', 'primary')))),
    ('src_tank_2_standby', Composed('src_tank_2_standby', 'tank_src_controllers', 'src_node',
                                    (('tank', 2), ('role', 'standby')))),
    ('mpc_standby', Composed('mpc_standby', 'tank_mpc', 'mpc_node', (('role', 'standby'),))),
    ('east=tank_src_controllers/src_node', Composed('east', 'tank_src_controllers',
                                                    'src_node')),
])
def test_an_entry_names_the_node_and_what_its_name_implies(text, expected):
    assert parse_entry(text) == expected
    assert parse_entry(text).cli_args()[:3] == ['--ros-args', '-r', f'__node:={expected.name}']


@pytest.mark.parametrize('text, reason', [
    ('src_tank_0', 'no node name of the line'),
    ('pump', 'no node name of the line'),
    ('x=tank_foxglove/foxglove_bridge', 'cannot run in a container'),
    ('x=tank_plant', 'no entry NAME or NAME=PACKAGE/EXECUTABLE'),
    ('9plant', 'no entry'),
    ('', 'no entry'),
])
def test_an_entry_that_names_nothing_composable_is_refused_with_the_reason(text, reason):
    with pytest.raises(CompositionError, match=reason):
        parse_entry(text)


def test_a_container_holds_each_node_once_and_at_least_one():
    with pytest.raises(CompositionError, match='listed twice: src_tank_1'):
        parse_entries(['src_tank_1', 'supervisor', 'src_tank_1'])
    with pytest.raises(CompositionError, match='at least one node'):
        parse_entries([])


def test_every_composable_factory_is_its_executables_node_class():
    """The table names the class each ``ros2 run`` executable's main() builds."""
    import importlib
    for (package, executable), factory in COMPOSABLE.items():
        module, cls = factory.split(':')
        assert module == f'{package}.{executable}', factory
        node_class = getattr(importlib.import_module(module), cls)
        assert 'node_options' in node_class.__init__.__code__.co_varnames, factory


def test_container_arguments_give_each_node_its_parameters_by_name():
    nodes = [NodeSpec('src_tank_1', 'tank_src_controllers', 'src_node',
                      {'tank': 1, 'tau_c_min': 3.0, 'use_sim_time': True}),
             NodeSpec('supervisor', 'tank_supervisor', 'supervisor_node',
                      {'scenario': '/a/q3_plug.yaml', 'areas_m2': [1.0, 2.0]})]
    argv = container_arguments('stations', nodes, ros_args)
    assert argv == [
        '--ros-args', '-r', '__node:=stations',
        '-p', 'nodes:=[src_tank_1=tank_src_controllers/src_node, '
              'supervisor=tank_supervisor/supervisor_node]',
        '-p', 'src_tank_1:tank:=1', '-p', 'src_tank_1:tau_c_min:=3.0',
        '-p', 'src_tank_1:use_sim_time:=true',
        '-p', 'supervisor:scenario:=/a/q3_plug.yaml', '-p', 'supervisor:areas_m2:=[1.0, 2.0]']


def two_hosts(**node_extra):
    station = dict({'name': 'src_tank_1', 'package': 'tank_src_controllers',
                    'executable': 'src_node', 'container': 'stations'}, **node_extra)
    return {'hosts': [
        {'name': 'a', 'coordinator': True, 'nodes': [
            {'name': 'plant', 'package': 'tank_plant', 'executable': 'plant_node'},
            station,
            {'name': 'supervisor', 'package': 'tank_supervisor',
             'executable': 'supervisor_node', 'container': 'stations',
             'parameters': {'structure': 'src_tracking'}}]},
        {'name': 'b', 'nodes': [
            {'name': 'src_tank_2', 'package': 'tank_src_controllers',
             'executable': 'src_node', 'container': 'east'}]}]}


def resolve(package, executable):
    return [f'/prefix/lib/{package}/{executable}']


def test_nodes_of_a_container_run_in_one_process_where_its_first_node_was():
    deployment = parse_deployment(two_hosts())
    processes = deployment.host_processes('a', resolve, base_env={})
    assert [(p.name, p.nodes) for p in processes] == [
        ('plant', ('plant',)), ('stations', ('src_tank_1', 'supervisor'))]
    container = processes[1].cmd
    assert container[0] == '/prefix/lib/tank_launch/line_container'
    assert 'supervisor:structure:=src_tracking' in container
    assert container[container.index('-p') + 1] == (
        'nodes:=[src_tank_1=tank_src_controllers/src_node, '
        'supervisor=tank_supervisor/supervisor_node]')
    assert [deployment.process_of(n) for n in ('plant', 'src_tank_1', 'src_tank_2')] == [
        'plant', 'stations', 'east']


@pytest.mark.parametrize('edit, where', [
    (lambda d: d['hosts'][0]['nodes'][1].update(container='plant'),
     "container 'plant' (on a) has a node's name"),
    (lambda d: d['hosts'][1]['nodes'][0].update(container='stations'),
     'container(s) stations on several hosts'),
    (lambda d: d['hosts'][0]['nodes'][1].update(ros_args=['--log-level', 'debug']),
     'hosts[0].nodes[1].ros_args: a node in a container takes no ros_args'),
    (lambda d: d['hosts'][0]['nodes'].append(
        {'name': 'bridge', 'package': 'tank_foxglove', 'executable': 'foxglove_bridge',
         'container': 'stations'}), 'hosts[0].nodes[3].container: tank_foxglove/'
                                    'foxglove_bridge cannot run in a container'),
    (lambda d: d['hosts'][0]['nodes'][1].update(container='9x'), 'hosts[0].nodes[1].container'),
])
def test_a_file_that_composes_what_it_cannot_names_the_key(edit, where):
    data = two_hosts()
    edit(data)
    with pytest.raises(DeploymentError, match=re.escape(where)):
        parse_deployment(data)


@pytest.mark.parametrize('standby', [False, True])
def test_run_system_compose_keeps_the_plant_alone_and_the_standbys_apart(standby):
    args = argparse.Namespace(tanks=3, realtime=True, speed=30.0, duration=30.0,
                              lockstep_timeout=10.0, mpc_param=[], no_respawn=False,
                              respawn_delay=0.5, max_restarts=5, standby=standby,
                              compose=True)
    deployment = line_deployment(Structure.MPC, args, LineParams(), 'q3_plug', 10.0, None)
    processes = deployment.host_processes('localhost', resolve, base_env={})
    held = {p.name: p.nodes for p in processes}
    primaries = ('supervisor', contract.ALARMS_NODE, 'src_tank_1', 'src_tank_2', 'src_tank_3',
                 'mpc')
    expected = {'plant': ('plant',), LINE_CONTAINER: primaries}
    if standby:
        expected[STANDBY_CONTAINER] = ('src_tank_1_standby', 'src_tank_2_standby',
                                       'src_tank_3_standby', 'mpc_standby')
    assert held == expected
    # Composed or not, every node gets the same parameters.
    separate = line_deployment(Structure.MPC, argparse.Namespace(**dict(
        vars(args), compose=False)), LineParams(), 'q3_plug', 10.0, None)
    assert [(n.name, n.parameters) for n in separate.nodes] == [
        (n.name, n.parameters) for n in deployment.nodes]


def test_the_fault_matrix_container_rows_fault_what_compose_puts_in_the_container():
    import runpy
    from system_helpers import ROOT
    matrix = runpy.run_path(str(ROOT / 'scripts' / 'fault_matrix.py'))
    args = argparse.Namespace(tanks=3, realtime=True, speed=60.0, duration=12.0,
                              lockstep_timeout=10.0, mpc_param=[], no_respawn=False,
                              respawn_delay=0.5, max_restarts=5, compose=True)
    deployment = line_deployment(Structure.SRC_TRACKING, args, LineParams(), 'q3_plug', 10.0,
                                 None)
    processes = deployment.host_processes('localhost', resolve, base_env={})
    held = {p.name: p.nodes for p in processes}
    assert matrix['CONTAINER'] == LINE_CONTAINER
    assert sorted(matrix['CONTAINED']) == sorted(held[LINE_CONTAINER])
