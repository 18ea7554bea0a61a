"""The structured QP's assembly: layout, H, A and the per-sample data against the plant.

Truth: trajectories of the plant model (tank_plant.model.TankLine) under random flows, and
the cost of eq. 32 (tank_mpc.problem.plan_cost). Mapped into the QP's scaled variables, a
plant trajectory must satisfy the QP's equality rows exactly (to round-off, 1e-9) and the
QP's objective must differ between two trajectories by COST_SCALE times the difference of
their costs (rel 1e-9; a constant of the objective, dropped in the QP, cancels).
"""
import numpy as np
from numpy.testing import assert_allclose
import pytest

from tank_mpc.problem import discrete_model, plan_cost, ProblemData
from tank_mpc.qp import (constraint_matrix, COST_SCALE, hessian, ocp_layout,
                         qp_data_function)
from tank_mpc.settings import MpcSettings
from tank_plant.model import LineParams, TankLine

LAYOUTS = [(1, 1, 0), (1, 4, 1), (3, 1, 0), (3, 6, 0), (3, 6, 3), (5, 4, 5)]


@pytest.mark.parametrize('n, big_n, ns', LAYOUTS)
def test_layout_places_every_variable_and_row_once(n, big_n, ns):
    m = n + 1
    lay = ocp_layout(n, m, big_n, ns)
    variables = np.concatenate([lay.h.ravel(), lay.p.ravel(), lay.u.ravel(), lay.s.ravel()])
    assert np.array_equal(np.sort(variables), np.arange(lay.n_variables)), \
        'h, p, u, s do not partition the variables'
    rows = np.concatenate([lay.level_rows.ravel(), lay.move_rows.ravel(),
                           lay.soft_rows.ravel(), (lay.soft_rows + ns).ravel()])
    assert np.array_equal(np.sort(rows), np.arange(lay.n_constraints)), \
        'the constraint rows are not partitioned'
    assert lay.n_variables == big_n * (m + ns) + (big_n - 1) * (n + m) + n
    assert len(lay.nx) == len(lay.nu) == len(lay.ng) == big_n + 1


def plant_trajectory(params, settings, h0, flows):
    plant = TankLine(params, list(h0))
    levels = [list(h0)]
    for u in flows:
        plant.step(list(u), settings.dt_min)
        levels.append(list(plant.levels_m))
    return np.array(levels)


@pytest.mark.parametrize('with_slacks', [False, True])
def test_plant_trajectories_satisfy_the_qp_and_its_cost_is_eq32(with_slacks):
    params = LineParams(n_tanks=3, areas_m2=(40.0, 50.0, 60.0))
    settings = MpcSettings(horizon_steps=8)
    n, m, big_n = params.n_tanks, params.n_flows, settings.horizon_steps
    ns = n if with_slacks else 0
    lay = ocp_layout(n, m, big_n, ns)
    weights = settings.weights(n)
    sigma = params.q_max_kg_min
    hess = np.asarray(hessian(lay, settings, weights, sigma).full())
    amat = np.asarray(constraint_matrix(lay, discrete_model(params, settings.dt_min)[1]
                                        * sigma).full())
    data_fn = qp_data_function(lay, params, settings, weights, level_bounds=not with_slacks)
    data = ProblemData(levels_m=np.array([3.9, 4.1, 4.05]),
                       prev_flows_kg_min=np.array([4500.0, 4400.0, 4450.0, 4500.0]),
                       flow_upper_kg_min=np.array([9000.0, 9000.0, 9000.0, 3500.0]),
                       flow_setpoint_kg_min=3500.0, level_setpoints_m=np.full(3, 4.0))
    packed = np.concatenate([data.levels_m, data.prev_flows_kg_min, data.flow_upper_kg_min,
                             [data.flow_setpoint_kg_min], data.level_setpoints_m])
    g, lbx, ubx, lba, uba = (np.asarray(v).ravel() for v in data_fn(packed))
    rng = np.random.default_rng(7)
    objectives, costs = [], []
    for trial in range(2):
        flows = rng.uniform(3000.0, 3500.0, (big_n, m))
        levels = plant_trajectory(params, settings, data.levels_m, flows)
        slacks = rng.uniform(0.0, 0.01, (big_n, n)) if with_slacks else None
        x = np.zeros(lay.n_variables)
        u_c = data.flow_upper_kg_min / 2.0
        x[lay.u] = (flows - u_c) / sigma
        x[lay.p] = x[lay.u[:-1]]
        x[lay.h] = levels[1:] - np.asarray(params.heights_m) / 2.0
        if with_slacks:
            x[lay.s] = slacks
        ax = amat @ x
        equality = np.concatenate([lay.level_rows.ravel(), lay.move_rows.ravel()])
        assert_allclose(ax[equality], lba[equality], rtol=0, atol=1e-9,
                        err_msg='a plant trajectory violates the QP dynamics')
        assert_allclose(lba[equality], uba[equality], rtol=0, atol=0,
                        err_msg='dynamics rows must be equalities')
        assert np.all(lbx <= x) and np.all(x <= ubx), 'an in-range trajectory is out of bounds'
        if with_slacks:
            assert np.all(lba - 1e-12 <= ax) and np.all(ax <= uba + 1e-12), \
                'the soft rows reject an in-range trajectory'
        objectives.append(0.5 * x @ hess @ x + g @ x)
        costs.append(plan_cost(settings, params, data, flows, levels, slacks))
    assert_allclose(objectives[1] - objectives[0], COST_SCALE * (costs[1] - costs[0]),
                    rtol=1e-9, atol=0, err_msg='QP objective is not eq. 32 (scaled)')
