"""The MPC node's estimate over DDS: what the in-process offset-free MPC computes, per sample.

Truth: the in-process closed loop (tank_sim.closed_loop) with the same pure estimator and
LineMpc, on an unmeasured leak (tank 2, 300 kg/min at 1 min) and an unmeasured q3 plug at
5 min (8 min in all: short, since every sample is a lockstep round trip). The node publishes
its estimate on /tank_line/mpc/estimate (contract.MPC_ESTIMATE); the run's bag holds it.
Lockstep: the same inputs in the same order, so the estimates agree to the solver's floating
point (as tests/test_system_mpc.py: 1e-6).
"""
import numpy as np
from numpy.testing import assert_allclose
import yaml

from system_helpers import assert_records_equal, read_record, run_script
from test_system_mpc import bag_data
from tank_msgs_py import contract
from tank_plant.model import LineParams
from tank_plant.scenario import load_scenario
from tank_sim.closed_loop import simulate
import pytest

pytestmark = pytest.mark.slow

DURATION_MIN = 8.0
PLUG_T_MIN = 5.0
DT_S = 10.0
SCENARIO = {'name': 'leak_then_unmeasured_plug', 'events': [
    {'t_min': 1.0, 'kind': 'leak', 'target': 2, 'value': 300.0},
    {'t_min': PLUG_T_MIN, 'kind': 'flow_max', 'target': 3, 'value': 3500.0,
     'measured': False}]}


def test_mpc_node_publishes_the_in_process_estimate(tmp_path):
    path = tmp_path / 'scenario.yaml'
    path.write_text(yaml.safe_dump(SCENARIO))
    bag = tmp_path / 'bag'
    run_script('run_system.py', '--structure', 'mpc', '--scenario', path, '--duration',
               DURATION_MIN, '--no-plot', '--out', tmp_path / 'run', '--record', bag)
    params = LineParams()
    scenario = load_scenario(str(path), params)
    expected = simulate(params, 'mpc', scenario, DURATION_MIN, fallback_structure=None)
    assert_records_equal(read_record(tmp_path / 'run' / 'timeseries.csv'), expected,
                         atol=1e-6, what='mpc node vs in-process')

    n = params.n_tanks
    fields = contract.mpc_estimate_fields(n)
    published = {round(values[0] / DT_S): dict(zip(fields, values))
                 for values in bag_data(bag, (contract.MPC_ESTIMATE,))[contract.MPC_ESTIMATE]}
    # Every sample of the record (the node may answer the sample after the last row too).
    assert set(range(len(expected))) <= set(published), 'a sample has no estimate'
    for k, result in enumerate(expected.mpc_results):
        got = published[k]
        e = result.estimate
        assert_allclose([got[f'd{i}_hat_kg_min'] for i in range(1, n + 1)],
                        e.disturbances_kg_min, rtol=0, atol=1e-6, err_msg=f'sample {k}: d^')
        assert_allclose([got[f'h{i}_hat_m'] for i in range(1, n + 1)], e.levels_m, rtol=0,
                        atol=1e-9, err_msg=f'sample {k}: h^')
        assert_allclose([got[f'q{j}_bound_kg_min'] for j in range(n + 1)],
                        result.flow_bounds_kg_min, rtol=0, atol=1e-6,
                        err_msg=f'sample {k}: flow bounds')
    # What the estimate says, checked against the scenario (the plant's truth).
    last = published[len(expected) - 1]
    assert abs(last['d2_hat_kg_min'] - 300.0) < 60.0, last
    plug = round(PLUG_T_MIN * 60.0 / DT_S)
    assert published[plug]['q3_bound_kg_min'] == 9000.0, 'the plug was not announced'
    assert published[plug + 1]['q3_bound_kg_min'] == 3500.0, 'the valve feedback revealed it'
    assert np.isfinite([v for row in published.values() for v in row.values()]).all()
