"""HPIPM called directly (tank_mpc.hpipm) and the line QP split into its stages.

Truth: the KKT system of an equality-constrained QP solved densely with numpy (bounds far
away, so HPIPM's answer must be that one), the box-clipped scalar optimum for an active bound,
and, for the line QP, the same QP solved through CasADi's own hpipm interface.
"""
import numpy as np
from numpy.testing import assert_allclose
import pytest

from tank_mpc.controller import LineMpc
from tank_mpc.hpipm import OcpDims, OcpQpSolver, translate_options
from tank_mpc.problem import ProblemData
from tank_mpc.qp import LineQp
from tank_mpc.qp_staging import StagedQp
from tank_mpc.settings import MpcSettings
from tank_plant.model import LineParams

TIGHT = {'mode': 'speed_abs', 'iter_max': 100, 'tol_comp': 1e-12}


def random_lq(rng, nx, nu, big_n):
    """Stage data of a random convex LQ problem with x_0 fixed (stage 0 has no state)."""
    dims = OcpDims(nx=(0,) + (nx,) * big_n, nu=(nu,) * big_n + (0,), ng=(0,) * (big_n + 1),
                   idxbx=((),) + (tuple(range(nx)),) * big_n,
                   idxbu=(tuple(range(nu)),) * big_n + ((),))
    x0 = rng.normal(size=nx)
    a = [rng.normal(scale=0.5, size=(nx, nx)) for _ in range(big_n)]
    b = [rng.normal(size=(nx, nu)) for _ in range(big_n)]
    q = [np.diag(rng.uniform(1.0, 2.0, nx)) for _ in range(big_n + 1)]
    r = [np.diag(rng.uniform(1.0, 2.0, nu)) for _ in range(big_n)]
    return dims, x0, a, b, q, r


def dense_solution(x0, a, b, q, r, big_n):
    """min sum 0.5 (x^T Q x + u^T R u), x_{k+1} = A x_k + B u_k, by the dense KKT system."""
    nx, nu = b[0].shape
    n_var = big_n * (nu + nx)              # [u_0 x_1 u_1 x_2 ... u_{N-1} x_N]
    u_at = [k * (nu + nx) + np.arange(nu) for k in range(big_n)]
    x_at = [k * (nu + nx) + nu + np.arange(nx) for k in range(big_n)]
    h = np.zeros((n_var, n_var))
    for k in range(big_n):
        h[np.ix_(u_at[k], u_at[k])] = r[k]
        h[np.ix_(x_at[k], x_at[k])] = q[k + 1]
    eq = np.zeros((big_n * nx, n_var))
    rhs = np.zeros(big_n * nx)
    for k in range(big_n):
        rows = k * nx + np.arange(nx)
        eq[np.ix_(rows, x_at[k])] = np.eye(nx)
        eq[np.ix_(rows, u_at[k])] = -b[k]
        if k == 0:
            rhs[rows] = a[0] @ x0
        else:
            eq[np.ix_(rows, x_at[k - 1])] = -a[k]
    kkt = np.block([[h, eq.T], [eq, np.zeros((len(rhs), len(rhs)))]])
    w = np.linalg.solve(kkt, np.concatenate([np.zeros(n_var), rhs]))[:n_var]
    return np.array([w[i] for i in u_at]), np.array([w[i] for i in x_at])


def fill(solver, dims, x0, a, b, q, r, bound):
    big_n = dims.n_stages
    for k in range(big_n):
        solver.matrix('B', k)[:] = b[k]
        if k == 0:
            solver.vector('b', 0)[:] = a[0] @ x0     # stage 0 has no state: A_0 x_0 is data
        else:
            solver.matrix('A', k)[:] = a[k]
        solver.matrix('R', k)[:] = r[k]
        solver.vector('lbu', k)[:] = -bound
        solver.vector('ubu', k)[:] = bound
    for k in range(1, big_n + 1):
        solver.matrix('Q', k)[:] = q[k]
        solver.vector('lbx', k)[:] = -1e3
        solver.vector('ubx', k)[:] = 1e3


@pytest.mark.parametrize('nx, nu, big_n, seed', [(1, 1, 3, 0), (3, 2, 10, 1), (5, 4, 40, 2)])
def test_unconstrained_solution_is_the_dense_kkt_solution(nx, nu, big_n, seed):
    rng = np.random.default_rng(seed)
    dims, x0, a, b, q, r = random_lq(rng, nx, nu, big_n)
    solver = OcpQpSolver(dims, TIGHT)
    fill(solver, dims, x0, a, b, q, r, bound=1e3)
    status, iterations = solver.solve()
    assert status == 0 and iterations > 0
    u_true, x_true = dense_solution(x0, a, b, q, r, big_n)
    u = np.array([solver.vector('u', k) for k in range(big_n)])
    x = np.array([solver.vector('x', k) for k in range(1, big_n + 1)])
    assert_allclose(u, u_true, rtol=0, atol=1e-7, err_msg='controls differ from the KKT solve')
    assert_allclose(x, x_true, rtol=0, atol=1e-7, err_msg='states differ from the KKT solve')


def test_an_active_bound_clips_the_control_and_carries_its_multiplier():
    # One stage: min 0.5 (x_1^2 + u^2) with x_1 = x_0 + u, x_0 = 4: u* = -2 unbounded; with
    # |u| <= 0.5 the bound is active (u = -0.5), its multiplier is dJ/du = -(x_1 + u) = 3.
    dims = OcpDims(nx=(0, 1), nu=(1, 0), ng=(0, 0), idxbx=((), (0,)), idxbu=((0,), ()))
    solver = OcpQpSolver(dims, TIGHT)
    solver.matrix('B', 0)[:] = 1.0
    solver.vector('b', 0)[:] = 4.0
    solver.matrix('R', 0)[:] = 1.0
    solver.matrix('Q', 1)[:] = 1.0
    solver.vector('lbu', 0)[:] = -0.5
    solver.vector('ubu', 0)[:] = 0.5
    solver.vector('lbx', 1)[:] = -1e3
    solver.vector('ubx', 1)[:] = 1e3
    assert solver.solve()[0] == 0
    assert_allclose(solver.vector('u', 0), [-0.5], atol=1e-8, err_msg='u is not clipped')
    assert_allclose(solver.vector('lam_lb', 0)[0], 3.0, atol=1e-6,
                    err_msg='lower-bound multiplier of u is not dJ/du')


@pytest.mark.parametrize('options, message', [({'mode': 'fastest'}, 'mode'),
                                              ({'tol_everything': 1.0}, 'option')])
def test_unknown_options_are_refused_before_hpipm_sees_them(options, message):
    # HPIPM itself exits the process on an unknown field: the binding must refuse first.
    with pytest.raises(ValueError, match=message):
        translate_options(options)


def test_casadi_option_names_mean_the_same_fields():
    assert translate_options({'res_m_max': 1e-7, 'mu0': 0.1}) == (
        'speed_abs', {'tol_comp': 1e-7, 'mu0': 0.1})


def test_a_qp_not_in_ocp_form_is_refused():
    params, settings = LineParams(n_tanks=2), MpcSettings(horizon_steps=4)
    qp = LineQp(params, settings, with_slacks=False)
    amat = qp.amat
    amat[0, qp.layout.h[2, 0]] = 1.0        # level row of interval 0 reaching h_3
    with pytest.raises(ValueError, match='another stage|gap row'):
        StagedQp(qp.layout, qp.hess, amat, {})


@pytest.mark.parametrize('with_slacks', [False, True])
def test_line_qp_direct_equals_casadis_hpipm_interface(with_slacks):
    params = LineParams(n_tanks=3, areas_m2=(40.0, 50.0, 60.0))
    data = ProblemData(levels_m=np.array([3.9, 4.1, 4.05]),
                       prev_flows_kg_min=np.array([4500.0, 4400.0, 4450.0, 4500.0]),
                       flow_upper_kg_min=np.array([9000.0, 9000.0, 9000.0, 3500.0]),
                       flow_setpoint_kg_min=3500.0, level_setpoints_m=np.full(3, 4.0))
    solutions = {name: LineQp(params, MpcSettings(horizon_steps=60, solver=name),
                              with_slacks).solve(data) for name in ('hpipm', 'hpipm_conic')}
    direct, conic = solutions['hpipm'], solutions['hpipm_conic']
    assert direct.success and conic.success, (direct.status, conic.status)
    assert direct.iterations == conic.iterations
    assert_allclose(direct.flows_kg_min, conic.flows_kg_min, rtol=0, atol=1e-6,
                    err_msg='direct and CasADi-interface plans differ (kg/min)')
    assert_allclose(direct.levels_m, conic.levels_m, rtol=0, atol=1e-9,
                    err_msg='direct and CasADi-interface level plans differ (m)')
    assert direct.level_multiplier == pytest.approx(conic.level_multiplier, rel=1e-6, abs=1e-12)


def test_twenty_tank_line_holds_its_steady_state():
    # The size whose build took 22 s through CasADi's interface (its time is the benchmark's
    # build row, not asserted here): at the nominal point the plan keeps every flow.
    mpc = LineMpc(LineParams(n_tanks=20), MpcSettings(horizon_steps=360))
    n = 20
    result = mpc.step(levels_m=[4.0] * n, prev_flows_kg_min=[4500.0] * (n + 1),
                      flow_maxima_kg_min=[9000.0] * (n + 1), tpm_setpoint_kg_min=4500.0,
                      level_setpoints_m=[4.0] * n)
    assert result.success, result.status
    assert_allclose(result.flows_kg_min, [4500.0] * (n + 1), rtol=0, atol=1e-3,
                    err_msg='20 tanks at their setpoints: the MPC must hold the flows')
