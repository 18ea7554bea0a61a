"""The discrete model, the collocation exactness it rests on, settings and the plan cost."""
import math

import numpy as np
from numpy.testing import assert_allclose
import pytest

from tank_mpc.collocation import radau_collocation_matrix, radau_points
from tank_mpc.problem import discrete_model, flow_setpoint, plan_cost, ProblemData, shift
from tank_mpc.settings import MpcSettings
from tank_plant.model import LineParams, TankLine


@pytest.mark.parametrize('n_tanks', [1, 3, 5])
def test_discrete_model_equals_the_plant_and_the_collocation(n_tanks):
    params = LineParams(n_tanks=n_tanks, areas_m2=tuple(40.0 + 5 * i for i in range(n_tanks)))
    dt = 1.0 / 6.0
    a, bd = discrete_model(params, dt)
    rng = np.random.default_rng(n_tanks)
    h = np.full(n_tanks, 4.0)
    plant = TankLine(params, list(h))
    for _ in range(20):
        u = rng.uniform(3000.0, 6000.0, n_tanks + 1)
        h_next = a @ h + bd @ u
        plant.step(list(u), dt)
        assert_allclose(plant.levels_m, h_next, rtol=0, atol=1e-12,
                        err_msg='exact discrete model differs from the plant')
        # Radau collocation on the element: h_c = h + dt sum_m M_cm f(h_m, u), f = B u.
        b = np.asarray(params.flow_to_level_rate())
        m = radau_collocation_matrix(3)
        h_points = h[None, :] + dt * (m @ np.tile(b @ u, (3, 1)))
        exact = h[None, :] + dt * radau_points(3)[:, None] * (b @ u)[None, :]
        assert_allclose(h_points, exact, rtol=0, atol=1e-12,
                        err_msg='collocation is not exact on the linear model')
        assert_allclose(h_points[-1], h_next, rtol=0, atol=1e-12,
                        err_msg='last Radau point is not the element end')
        h = h_next


@pytest.mark.parametrize('maxima, tpm, expected', [
    ([9000, 9000, 9000, 9000], 4500, 4500),
    ([9000, 9000, 9000, 3500], 4500, 3500),
    ([9000, 2250, 9000, 9000], 4500, 2250),
    ([9000, 9000, 9000, 3500], 3000, 3000),
])
def test_flow_setpoint_is_the_lowest_of_the_flows_setpoints(maxima, tpm, expected):
    assert flow_setpoint(maxima, tpm) == expected


def test_plan_cost_is_eq32():
    params = LineParams()
    settings = MpcSettings(horizon_steps=2)
    data = ProblemData(np.full(3, 4.0), np.full(4, 4500.0), np.full(4, 9000.0), 3500.0,
                       np.full(3, 4.0))
    flows = np.array([[4400.0, 4400.0, 4400.0, 3500.0], [4300.0, 4300.0, 4300.0, 3500.0]])
    levels = np.array([[4.0] * 3, [4.0, 4.0, 4.01], [4.0, 4.0, 4.02]])
    expected = (1000 * (0.01 ** 2 + 0.02 ** 2)
                + 1e-4 * (3 * 900 ** 2 + 3 * 800 ** 2)
                + 1e-2 * (3 * 100 ** 2 + 1000 ** 2 + 3 * 100 ** 2))
    assert math.isclose(plan_cost(settings, params, data, flows, levels), expected,
                        rel_tol=1e-12)
    slacks = np.array([[0.0, 0.0, -1e-9], [0.0, 0.0, 0.1]])
    with_slack = plan_cost(settings, params, data, flows, levels, slacks)
    assert math.isclose(with_slack - expected, 1e5 * 0.1 + 1e5 * 0.01, rel_tol=1e-9), \
        'slack penalty: linear + quadratic, negative (solver round-off) slacks cost nothing'


def test_shift_repeats_the_last_row():
    a = np.arange(8.0).reshape(4, 2)
    assert_allclose(shift(a), [[2, 3], [4, 5], [6, 7], [6, 7]], rtol=0, atol=0)
    assert_allclose(shift(a, 10), [[6, 7]] * 4, rtol=0, atol=0)


@pytest.mark.parametrize('kwargs, message', [
    ({'horizon_steps': 0}, 'horizon_steps'),
    ({'dt_min': -1.0}, 'dt_min'),
    ({'formulation': 'lp'}, 'formulation'),
    ({'formulation': 'ipopt', 'solver': 'hpipm'}, 'IPOPT'),
    ({'solver': 'gurobi'}, 'QP solver'),
    ({'max_iterations': 0}, 'max_iterations'),
    ({'time_budget_s': 0.0}, 'time_budget_s'),
    ({'failures_until_failed': 0}, 'failures_until_failed'),
    ({'level_slack_quadratic_weight': 0.0}, 'quadratic'),
    ({'collocation_degree': 0}, 'collocation_degree'),
])
def test_settings_are_validated(kwargs, message):
    with pytest.raises(ValueError, match=message):
        MpcSettings(**kwargs)


def test_weights_scalar_or_per_variable():
    q, w, r = MpcSettings().weights(3)
    assert_allclose(q, [1000.0] * 3, rtol=0, atol=0)
    assert_allclose(w, [1e-4] * 4, rtol=0, atol=0)
    assert_allclose(r, [1e-2] * 4, rtol=0, atol=0)
    with pytest.raises(ValueError, match='level_weight needs a scalar or 3 values'):
        MpcSettings(level_weight=(1.0, 2.0)).weights(3)
