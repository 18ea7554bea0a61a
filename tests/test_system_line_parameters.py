"""One line, one model: every node builds its model from the same line parameters.

The start script gives every node the same LINE_PARAMETERS values; each node turns them into
its LineParams. A plant started with other tank areas therefore gets stations tuned for, and
an MPC that predicts with, those areas (before, the MPC node ignored ``areas_m2``).

The parameter files (``src/tank_plant/config/<structure>.yaml``, for ``ros2 run ...
--params-file``) give each node what the start script gives it in real time x60: every key
is in that node's parameter table, in its range, and equal to the start script's value (or
the table's default where the script sets none).
"""
import argparse
from pathlib import Path

import numpy as np
from numpy.testing import assert_allclose
import pytest
import rclpy
import yaml

from ros2_lite.api.ament import ros_args
from tank_launch.line import node_specs
from tank_msgs_py.contract import Structure
from tank_msgs_py.param_table import check_value, find, LINE_PARAMETER_NAMES
from tank_plant.model import LineParams

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent
AREAS = [40.0, 55.2655, 70.0]
RHO = 1000.0


def specs_for(structure, params=None, realtime=False, speed=1.0):
    """{node: parameters} that run_system.py gives the line of ``structure`` (3 tanks of
    AREAS unless ``params``)."""
    params = params or LineParams(n_tanks=3, areas_m2=tuple(AREAS))
    args = argparse.Namespace(tanks=3, realtime=realtime, speed=speed, duration=10.0,
                              lockstep_timeout=10.0, mpc_param=[], state_dir=None)
    return {name: p for name, _pkg, _exe, p in
            node_specs(Structure(structure), args, params, 'q3_plug.yaml', 10.0)}


def test_start_script_gives_every_node_the_same_line():
    specs = specs_for('mpc')
    assert set(specs) == {'plant', 'supervisor', 'alarms', 'src_tank_1', 'src_tank_2',
                          'src_tank_3', 'mpc'}
    for name, p in specs.items():
        line = {k: p[k] for k in LINE_PARAMETER_NAMES}
        assert line == {k: specs['plant'][k] for k in LINE_PARAMETER_NAMES}, name
    assert specs['plant']['areas_m2'] == AREAS


def build(node_class, parameters):
    """A node constructed in-process with ``--ros-args -p`` overrides (default context)."""
    rclpy.init(args=ros_args(parameters))
    try:
        node = node_class()
        node.destroy_node()
        return node
    finally:
        rclpy.try_shutdown()


def test_a_plant_with_other_areas_gets_an_mpc_and_stations_that_model_them():
    from tank_mpc.mpc_node import MpcNode
    from tank_plant.plant_node import PlantNode
    from tank_src_controllers.src_node import SrcNode
    from tank_src_controllers.structures import TankStation
    specs = specs_for('mpc')
    plant = build(PlantNode, dict(specs['plant'], autostart=False))
    mpc = build(MpcNode, dict(specs['mpc'], horizon_steps=12))
    station = build(SrcNode, specs['src_tank_2'])
    assert plant.params.areas_m2 == tuple(AREAS)
    assert mpc.mpc.params == plant.params, 'the MPC models another line than the plant'
    # Its prediction is the plant's physics: h_{k+1} - h_k = dt (q_{i-1} - q_i) / (rho A_i).
    result = mpc.mpc.step([3.5, 4.0, 4.2], [4500.0] * 4, [9000.0] * 4, 4500.0, [4.0] * 3)
    assert result.success, result.status
    q, h = result.planned_flows_kg_min, result.planned_levels_m
    dt_min = 10.0 / 60.0
    expected = dt_min * (q[:, :-1] - q[:, 1:]) / (RHO * np.array(AREAS))
    assert_allclose(np.diff(h, axis=0), expected, rtol=1e-9, atol=1e-9,
                    err_msg='MPC prediction does not use the plant\'s tank areas')
    assert station.protocol.station.kc == pytest.approx(TankStation(2, plant.params).kc,
                                                        rel=1e-12)
    assert station.protocol.station.kc != pytest.approx(TankStation(2, LineParams()).kc), \
        'station 2 is not tuned for its own area'


def node_tables():
    """{node name prefix: parameter table} of the line's nodes."""
    from tank_mpc.mpc_node import PARAMETERS as MPC
    from tank_plant.plant_node import PARAMETERS as PLANT
    from tank_src_controllers.src_node import PARAMETERS as STATION
    from tank_supervisor.supervisor_node import PARAMETERS as SUPERVISOR
    return {'plant': PLANT, 'supervisor': SUPERVISOR, 'src_tank_': STATION, 'mpc': MPC}


@pytest.mark.parametrize('structure', [s.value for s in Structure])
def test_a_parameter_file_gives_each_node_what_the_start_script_gives_it(structure):
    path = ROOT / 'src' / 'tank_plant' / 'config' / f'{structure}.yaml'
    sections = yaml.safe_load(path.read_text())
    common = sections.pop('/**')['ros__parameters']
    specs = specs_for(structure, LineParams(n_tanks=3), realtime=True, speed=60.0)
    # The alarm node takes the line's keys alone (the /** section): no section of its own.
    assert set(sections) == set(specs) - {'alarms'}, f'{path.name}: nodes {sorted(sections)}'
    tables = node_tables()
    for node, section in sections.items():
        table = next(t for prefix, t in tables.items() if node.startswith(prefix))
        for key, value in dict(common, **section['ros__parameters']).items():
            try:
                row = find(table, key)
            except KeyError:
                raise AssertionError(f'{path.name}: {node} has no parameter {key}') from None
            assert check_value(row, value) is None, f'{path.name}: {node}: ' \
                f'{check_value(row, value)}'
            expected = specs[node].get(key, row.default)
            assert value == expected, f'{path.name}: {node}.{key} = {value!r}, the start ' \
                f'script gives {expected!r}'
