"""Node-level behaviour: refused parameters, and lockstep never hanging silently.

Every process is started as `ros2 run` would start it and stopped with SIGTERM by PID.
A refusal at start is on stderr only: the test checks the exit status and the reason's key
phrase. The lockstep timeout's message is the pure step gate's (tank_plant.step_gate) for
what the plant had received: the test builds the same gate state and expects that message.
"""
import pytest

from system_helpers import node_process
from tank_msgs_py import codec
from tank_msgs_py.conditions import Conditions
from tank_msgs_py.contract import Structure
from tank_plant.model import LineParams
from tank_plant.step_gate import LOCKSTEP, StepGate

#: Its tests share a module-scoped fixture: one xdist worker builds it (conftest.py).
pytestmark = pytest.mark.xdist_group('test_system_nodes')

LOCKSTEP_TIMEOUT_S = 2.0


# (case id, package, executable, parameters, key phrase of the reason on stderr)
REFUSED = [
    ('plant_dt', 'tank_plant', 'plant_node', {'dt_s': -1.0}, 'dt_s'),
    ('plant_mode', 'tank_plant', 'plant_node', {'mode': 'fast'},
     "'fast' is not one of lockstep, realtime"),
    ('plant_areas', 'tank_plant', 'plant_node', {'areas_m2': '[50.0, -1.0, 50.0]'},
     'areas_m2: -1.0 outside'),
    ('plant_initial_flows', 'tank_plant', 'plant_node',
     {'n_tanks': 3, 'initial_flows_kg_min': '[1.0, 2.0]'}, 'initial_flows_kg_min needs 4 values'),
    # The OPC UA backend (docs/plant_io.md): what it needs to reach a PLC.
    ('plant_backend', 'tank_plant', 'plant_node', {'backend': 'modbus'},
     "'modbus' is not one of sim, opcua"),
    ('plant_opcua_endpoint', 'tank_plant', 'plant_node',
     {'backend': 'opcua', 'endpoint': 'http://plc:4840'}, 'needs endpoint:=opc.tcp://'),
    ('plant_opcua_pki', 'tank_plant', 'plant_node',
     {'backend': 'opcua', 'endpoint': 'opc.tcp://127.0.0.1:4840'}, 'needs pki_dir:=DIR'),
    ('plant_opcua_tag_map', 'tank_plant', 'plant_node',
     {'backend': 'opcua', 'endpoint': 'opc.tcp://127.0.0.1:4840', 'pki_dir': 'unused_pki',
      'tag_map': 'no_such_map.yaml'}, 'cannot read the tag map'),
    ('src_tank', 'tank_src_controllers', 'src_node', {'tank': 5, 'n_tanks': 3},
     'tank 5 outside 1..3'),
    ('src_structure', 'tank_src_controllers', 'src_node', {'structure': 'mpc'},
     "'mpc' is not one of"),
    ('supervisor_structure', 'tank_supervisor', 'supervisor_node', {'structure': 'bogus'},
     "'bogus' is not one of"),
    ('supervisor_scenario', 'tank_supervisor', 'supervisor_node',
     {'scenario': 'no_such_scenario'}, "unknown scenario 'no_such_scenario'"),
    # A container (tank_launch.composition): what it cannot hold, and a node it holds refused.
    ('container_unknown', 'tank_launch', 'line_container', {'nodes': '[src_tank_1, pump]'},
     "'pump' is no node name of the line"),
    ('container_twice', 'tank_launch', 'line_container', {'nodes': '[plant, plant]'},
     'listed twice: plant'),
    ('container_station', 'tank_launch', 'line_container',
     {'nodes': '[supervisor, src_tank_5]', 'n_tanks': 3}, 'tank 5 outside 1..3'),
]
REFUSED_IDS = [c[0] for c in REFUSED]


@pytest.fixture(scope='module')
def refused_nodes(tmp_path_factory):
    """Every REFUSED case's node, all started at once (each exits by itself at start)."""
    log_dir = tmp_path_factory.mktemp('refused')
    procs = {case: node_process(case, package, executable, parameters, log_dir)
             for case, package, executable, parameters, _reason in REFUSED}
    try:
        for proc in procs.values():
            proc.start()
        yield procs
    finally:
        for proc in procs.values():
            if proc.pid is not None:
                proc.stop()


@pytest.mark.parametrize('case', REFUSED_IDS)
def test_out_of_range_parameter_is_refused_with_a_reason(refused_nodes, case):
    _case, _package, executable, parameters, reason = REFUSED[REFUSED_IDS.index(case)]
    proc = refused_nodes[case]
    code = proc.wait(timeout_s=60)
    assert code == 2, f'{executable} {parameters} was not refused:\n{proc.output()}'
    assert reason in proc.output(), proc.output()
    assert 'Traceback' not in proc.output(), proc.output()


def test_lockstep_timeout_names_the_missing_station(tmp_path):
    """Station 2 is never started: the plant must say so and exit with status 3."""
    common = {'n_tanks': 3}
    procs = [node_process('plant', 'tank_plant', 'plant_node',
                          dict(common, lockstep_timeout_s=LOCKSTEP_TIMEOUT_S), tmp_path),
             node_process('supervisor', 'tank_supervisor', 'supervisor_node', common, tmp_path)]
    procs += [node_process(f'src_tank_{i}', 'tank_src_controllers', 'src_node',
                           dict(common, tank=i), tmp_path) for i in (1, 3)]
    try:
        for proc in procs:
            proc.start()
        code = procs[0].wait(timeout_s=60)
    finally:
        for proc in procs:
            proc.stop()
    log = procs[0].output()
    assert code == 3, f'plant exit {code}:\n{log}'
    # What the plant had at sample 0: conditions, disturbances and station 3's q3. The stations
    # upstream of the gap (tank 1 waits for tank 2) did not answer: q0, q1 and q2 are missing.
    params = LineParams(n_tanks=3)
    gate = StepGate(params.n_flows, LOCKSTEP, params.nominal_flows(), LOCKSTEP_TIMEOUT_S)
    gate.sample_published(0.0, 0.0)
    gate.add_conditions(0.0, Conditions(tuple(params.default_flow_maxima()), 4500.0,
                                        (4.0,) * 3, Structure.SRC_TRACKING))
    gate.add_disturbances(0.0, codec.DisturbancesMsg(
        0.0, tuple(params.default_flow_maxima()), (0.0,) * 3))
    gate.add_setpoints(0.0, 3, [4500.0])
    expected = gate.describe_missing()
    assert 'src_node of tank 2' in expected and 'flow setpoints q0, q1, q2)' in expected
    assert expected in log, f'expected "{expected}" in:\n{log}'
