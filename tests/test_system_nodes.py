"""Node-level behaviour: refused parameters, and lockstep never hanging silently.

Every process is started as `ros2 run` would start it and stopped with SIGTERM by PID.
"""
import pytest

from system_helpers import node_process

LOCKSTEP_TIMEOUT_S = 2.0


@pytest.mark.parametrize('package,executable,parameters,reason', [
    ('tank_plant', 'plant_node', {'dt_s': -1.0}, 'dt_s'),
    ('tank_plant', 'plant_node', {'mode': 'fast'}, "'fast' is not one of lockstep, realtime"),
    ('tank_plant', 'plant_node', {'areas_m2': '[50.0, -1.0, 50.0]'}, 'areas_m2: -1.0 outside'),
    ('tank_plant', 'plant_node', {'n_tanks': 3, 'initial_flows_kg_min': '[1.0, 2.0]'},
     'initial_flows_kg_min needs 4 values'),
    ('tank_src_controllers', 'src_node', {'tank': 5, 'n_tanks': 3}, 'tank 5 outside 1..3'),
    ('tank_src_controllers', 'src_node', {'structure': 'mpc'}, "'mpc' is not one of"),
    ('tank_supervisor', 'supervisor_node', {'structure': 'bogus'}, "'bogus' is not one of"),
    ('tank_supervisor', 'supervisor_node', {'scenario': 'no_such_scenario'},
     "unknown scenario 'no_such_scenario'"),
])
def test_out_of_range_parameter_is_refused_with_a_reason(tmp_path, package, executable,
                                                         parameters, reason):
    proc = node_process('node', package, executable, parameters, tmp_path).start()
    try:
        code = proc.wait(timeout_s=60)
    finally:
        proc.stop()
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
    assert 'lockstep timeout' in log and 'src_node of tank 2' in log, log
    # Station 3 answered, so tank 3's flow is not reported missing, and the stations
    # upstream of the gap (tank 1 waits for tank 2) are: q0, q1 and q2 are missing.
    assert 'flow setpoints q0, q1, q2)' in log, log
