"""A retune during a lockstep run equals the in-process run with the same retune at that sample.

Truth: tank_sim.closed_loop.simulate, the same pure core in one process, with
``TankStation.retune`` called before sample K+1. The distributed line (plant, supervisor, three
stations as `ros2 run` starts them) holds at sample K (the plant's ``duration_min``); the test
waits until every station has answered K, retunes station 2 with ``ros2 param set``, and lets
the plant continue (``ros2 param set /plant duration_min``). Every level of every sample must
equal the in-process run to 1e-9, and differ from a run without the retune (so the retune did
something the comparison can see).
"""

import numpy as np

from cli_helpers import ros2 as cli_ros2
from system_helpers import env, LevelsWatcher, node_process
from tank_msgs_py import contract
from tank_msgs_py.param_table import LINE_PARAMETERS
from tank_plant.model import LineParams
from tank_plant.scenario import load_scenario
from tank_sim.closed_loop import simulate
import pytest

pytestmark = pytest.mark.slow

DT_S = 10.0
HOLD_K = 75            # hold after sample 75 (12.5 min: the q3 plug at 10 min is acting)
END_MIN = 25.0         # then continue to 25 min (150 samples)
TAU_C_NEW_MIN = 1.0    # station 2: from the report's 3 min to 1 min
STRUCTURE = 'src_bias'
SCENARIO = 'q3_plug'
DEADLINE_S = 120.0


def ros2(*args):
    result = cli_ros2(env(), *args, timeout=120)
    assert result.returncode == 0, (args, result.stdout, result.stderr)
    return result


def in_process(retune: bool):
    params = LineParams.from_parameters({p.name: p.default for p in LINE_PARAMETERS})

    def before_sample(k, control):
        if retune and k == HOLD_K + 1:
            control.src.stations[1].retune(TAU_C_NEW_MIN)
    record = simulate(params, STRUCTURE, load_scenario(SCENARIO, params), END_MIN,
                      DT_S / 60.0, before_sample=before_sample)
    return np.array(record.levels)


def test_retune_in_lockstep_equals_in_process(tmp_path):
    common = {'use_sim_time': True}
    procs = [node_process('plant', 'tank_plant', 'plant_node',
                          dict(common, duration_min=HOLD_K * DT_S / 60.0,
                               lockstep_timeout_s=60.0), tmp_path),
             node_process('supervisor', 'tank_supervisor', 'supervisor_node',
                          dict(common, structure=STRUCTURE, scenario=SCENARIO), tmp_path)]
    procs += [node_process(f'src_tank_{i}', 'tank_src_controllers', 'src_node',
                           dict(common, structure=STRUCTURE, tank=i), tmp_path)
              for i in (1, 2, 3)]
    watcher = LevelsWatcher(topics=(contract.FLOW_SETPOINTS,))
    try:
        for proc in procs:
            proc.start()
        hold_t = HOLD_K * DT_S

        def all_answered_hold():
            firsts = {int(d[1]) for d in watcher.received[contract.FLOW_SETPOINTS]
                      if abs(d[0] - hold_t) < 1e-6}
            return firsts == {0, 2, 3}
        assert watcher.spin_until(all_answered_hold, DEADLINE_S), \
            [p.output() for p in procs]
        ros2('param', 'set', '/src_tank_2', 'tau_c_min', str(TAU_C_NEW_MIN))
        ros2('param', 'set', '/plant', 'duration_min', str(END_MIN))
        end_t = END_MIN * 60.0
        assert watcher.wait_until(end_t, DEADLINE_S), procs[0].output()
        assert procs[0].wait_for_output(r'continuing from 12.5 min to 25 min', 10)
    finally:
        watcher.close()
        for proc in procs:
            if proc.pid is not None:
                proc.stop()
    samples = int(round(END_MIN * 60.0 / DT_S))
    distributed = np.array([watcher.levels[k * DT_S] for k in range(samples)])
    with_retune, without = in_process(True), in_process(False)
    np.testing.assert_allclose(distributed, with_retune, rtol=0, atol=1e-9,
                               err_msg='lockstep run with a retune differs from in-process')
    assert np.abs(with_retune - without).max() > 1e-3, 'the retune changed nothing visible'
    np.testing.assert_allclose(with_retune[:HOLD_K + 1], without[:HOLD_K + 1], rtol=0,
                               atol=0, err_msg='the retune acted before its sample')
