"""The report's MPC in closed loop against an independent implementation, and QP == IPOPT.

Reference numbers (the report's formulation, section 3.5: 10 s samples, N = 360,
Q = 1000 I, W = 1e-4 I, R = 1e-2 I; A = pi*16 m^2, 3 tanks, levels 4 m, flows 4500 kg/min;
q3 maximum 4500 -> 3500 kg/min at t = 10 min), printed as a reference implementation gave
them and kept here as the targets both formulations must meet:

* first move at the plug sample q = [4402.4, 4401.5, 4397.3, 3500] kg/min;
* largest level deviations +0.0024, +0.0061, +0.025 m;
* all flows within 10 kg/min of 3500 from about 63 min after the plug.

The first move is also checked against an independent solve that shares no code with the
MPC (:func:`dense_first_move`): the same QP written out from the physics (the levels as the
running sum of the net flows over the tanks' capacities), its Hessian and gradient formed
densely with numpy, and its box constraints handled by an active-set loop on the KKT
system. The levels' bounds (0..8 m) are far from active on this step (deviations of cm).

Cost of the suite: IPOPT takes ~50 ms per sample, so it runs only from the plug sample for
SHORTENED_WINDOW_MIN (the whole transient: the settling time above is 63 min) instead of the
full 120 min; the QP runs the full 120 min. Starting IPOPT at the plug sample from the nominal
state is exact, not an approximation: before the plug the line is at the nominal steady
state and the MPC holds it (checked below on the QP run and on IPOPT's first solve). The two
IPOPT runs are independent and run at the same time, one in a worker process.
"""
from concurrent.futures import ProcessPoolExecutor
import multiprocessing

import numpy as np
from numpy.testing import assert_allclose
import pytest

from tank_mpc import LineMpc, MpcSettings
from mpc_runs import run_mpc
from tank_plant.model import LineParams

#: Full MPC closed-loop runs (minutes here): the full suite only.
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group('test_mpc_closed_loop')]

PLUG_T_MIN = 10.0
FULL_RUN_MIN = 120.0
#: SHORTENED (IPOPT only): minutes simulated from the plug sample on.
SHORTENED_WINDOW_MIN = 70.0
DT = 1.0 / 6.0
PLUG_SAMPLE = int(round(PLUG_T_MIN / DT))
WINDOW = int(round(SHORTENED_WINDOW_MIN / DT))

CASES = {
    'q3': (3, 3500.0),
    'q1': (1, 2250.0),
}

REFERENCE_FIRST_MOVE_Q3 = [4402.4, 4401.5, 4397.3, 3500.0]
REFERENCE_MAX_DEVIATION_Q3 = [0.0024, 0.0061, 0.025]
REFERENCE_SETTLING_MIN = 63.0


@pytest.fixture(scope='module')
def params():
    return LineParams()          # A = pi * 4^2 = pi * 16 m^2, 3 tanks, heights 8 m


def ipopt_run(name):
    """IPOPT from the plug sample on (SHORTENED), nominal state, plug in place."""
    params = LineParams()
    mpc = LineMpc(params, MpcSettings(formulation='ipopt', time_budget_s=30.0))
    flow, value = CASES[name]
    maxima = params.default_flow_maxima()
    maxima[flow] = value
    return run_mpc(mpc, SHORTENED_WINDOW_MIN, flow_maxima_kg_min=maxima, t0_min=PLUG_T_MIN)


@pytest.fixture(scope='module')
def qp_runs(params):
    """The QP (default settings) on the full 120 min of each case."""
    runs = {}
    mpc = LineMpc(params, MpcSettings(formulation='qp'))
    for name, (flow, value) in CASES.items():
        mpc.reset()
        runs[name] = run_mpc(mpc, FULL_RUN_MIN, changes=[(flow, value, PLUG_T_MIN)])
    return runs


@pytest.fixture(scope='module')
def ipopt_runs():
    """Both IPOPT runs at the same time: q1 in a worker process, q3 in this one.

    The worker is spawned (nothing of this process's ROS or solver state is forked) and
    joined before the fixture returns.
    """
    context = multiprocessing.get_context('spawn')
    with ProcessPoolExecutor(max_workers=1, mp_context=context) as pool:
        q1 = pool.submit(ipopt_run, 'q1')
        runs = {'q3': ipopt_run('q3')}
        runs['q1'] = q1.result()
    return runs


def dense_first_move(params, maxima, h0, u_prev, u_s, h_s, n_steps=360, dt_min=DT,
                     q_weight=1000.0, w_weight=1e-4, r_weight=1e-2, max_iterations=50):
    """The first flows q_0..q_N of the MPC's QP at one sample, solved densely (numpy only).

    min sum_k Q |h_k+1 - h_s|^2 + W |u_k - u_s|^2 + R |u_k - u_k-1|^2 (u_-1 = u_prev),
    h_k+1 = h0 + dt sum_j<=k B u_j with (B u)_i = (q_i-1 - q_i) / (rho A_i), 0 <= u <= maxima.
    Primal active set: solve the KKT system with the fixed variables at their bounds, fix
    those that leave their box, free those whose multiplier has the wrong sign.
    """
    n, m = params.n_tanks, params.n_tanks + 1
    rate = np.zeros((n, m))
    for i, area in enumerate(params.areas_m2):
        rate[i, i], rate[i, i + 1] = 1.0, -1.0
        rate[i] /= params.rho_kg_m3 * area
    running_sum = np.kron(np.tril(np.ones((n_steps, n_steps))), dt_min * rate)
    moves = np.kron(np.eye(n_steps) - np.eye(n_steps, k=-1), np.eye(m))
    level_offset = np.tile(np.asarray(h0, float) - np.asarray(h_s, float), n_steps)
    first_move_ref = np.concatenate([np.asarray(u_prev, float), np.zeros(m * (n_steps - 1))])
    hess = 2.0 * (q_weight * running_sum.T @ running_sum + w_weight * np.eye(m * n_steps)
                  + r_weight * moves.T @ moves)
    grad = 2.0 * (q_weight * running_sum.T @ level_offset - w_weight * u_s
                  - r_weight * moves.T @ first_move_ref)
    lower, upper = np.zeros(m * n_steps), np.tile(np.asarray(maxima, float), n_steps)
    at_lower, at_upper = np.zeros(m * n_steps, bool), np.zeros(m * n_steps, bool)
    for _ in range(max_iterations):
        fixed = at_lower | at_upper
        x = np.where(at_upper, upper, 0.0)
        free = ~fixed
        x[free] = np.linalg.solve(hess[np.ix_(free, free)],
                                  -(grad[free] + hess[np.ix_(free, fixed)] @ x[fixed]))
        multiplier = hess @ x + grad
        leaving_low, leaving_high = free & (x < lower - 1e-9), free & (x > upper + 1e-9)
        wrong_low, wrong_high = at_lower & (multiplier < -1e-9), at_upper & (multiplier > 1e-9)
        if not (leaving_low.any() or leaving_high.any() or wrong_low.any()
                or wrong_high.any()):
            return x[:m]
        at_lower = (at_lower & ~wrong_low) | leaving_low
        at_upper = (at_upper & ~wrong_high) | leaving_high
    raise AssertionError(f'the active set did not settle in {max_iterations} iterations')


@pytest.mark.parametrize('formulation', ['qp', 'ipopt'])
def test_first_move_at_the_plug_equals_an_independent_dense_solve(formulation, params):
    """One solve at the plug sample from the nominal state: the MPC against the dense QP."""
    maxima = params.default_flow_maxima()
    maxima[3] = 3500.0
    nominal_levels, nominal_flows = params.nominal_levels(), params.nominal_flows()
    independent = dense_first_move(params, maxima, nominal_levels, nominal_flows, 3500.0,
                                   nominal_levels)
    assert_allclose(independent, REFERENCE_FIRST_MOVE_Q3, rtol=0, atol=0.05,
                    err_msg='the dense solve against the printed reference')
    mpc = LineMpc(params, MpcSettings(formulation=formulation, time_budget_s=30.0))
    result = mpc.step(nominal_levels, nominal_flows, maxima, 4500.0, nominal_levels)
    assert result.success, result.status
    assert_allclose(result.flows_kg_min, independent, rtol=0, atol=0.01,
                    err_msg=f'{formulation}: first move against the dense solve (kg/min)')


def settling_minutes_after_plug(run, capacity, band=10.0):
    """First time after which all flows stay within ``band`` of ``capacity``."""
    off = np.where(np.abs(run.flows_kg_min - capacity).max(axis=1) > band)[0]
    return run.t_min[off[-1] + 1] - PLUG_T_MIN


def test_qp_holds_the_nominal_state_before_the_plug(qp_runs):
    for name, run in qp_runs.items():
        before = slice(0, PLUG_SAMPLE)
        assert_allclose(run.flows_kg_min[before], 4500.0, rtol=0, atol=1e-6,
                        err_msg=f'{name}: flows moved before the plug')
        assert_allclose(run.levels_m[:PLUG_SAMPLE + 1], 4.0, rtol=0, atol=1e-9,
                        err_msg=f'{name}: levels moved before the plug')
        assert all(r.success for r in run.results), f'{name}: a QP solve failed'


def test_ipopt_holds_the_nominal_state(params):
    mpc = LineMpc(params, MpcSettings(formulation='ipopt'))
    result = mpc.step([4.0] * 3, [4500.0] * 4, [9000.0] * 4, 4500.0, [4.0] * 3)
    assert result.success, result.status
    assert_allclose(result.flows_kg_min, 4500.0, rtol=0, atol=1e-3,
                    err_msg='IPOPT moves the flows at the nominal steady state')


@pytest.mark.parametrize('formulation', ['qp', 'ipopt'])
def test_first_move_at_the_plug_matches_the_reference(formulation, qp_runs, ipopt_runs):
    run = qp_runs['q3'] if formulation == 'qp' else ipopt_runs['q3']
    k = PLUG_SAMPLE if formulation == 'qp' else 0
    # Printed to 0.1 kg/min: agreement to half a unit in the last place.
    assert_allclose(run.flows_kg_min[k], REFERENCE_FIRST_MOVE_Q3, rtol=0, atol=0.05,
                    err_msg=f'{formulation}: first move after the q3 plug')


@pytest.mark.parametrize('formulation', ['qp', 'ipopt'])
def test_largest_level_deviations_match_the_reference(formulation, qp_runs, ipopt_runs):
    run = qp_runs['q3'] if formulation == 'qp' else ipopt_runs['q3']
    levels = np.vstack([run.levels_m, run.final_levels_m])
    deviation = (levels - 4.0).max(axis=0)
    # Printed to two significant digits: half a unit in the last place.
    for tank, (value, reference, atol) in enumerate(zip(deviation, REFERENCE_MAX_DEVIATION_Q3,
                                                        [0.5e-4, 0.5e-4, 0.5e-3]), start=1):
        assert_allclose(value, reference, rtol=0, atol=atol,
                        err_msg=f'{formulation}: largest deviation of tank {tank}, q3 plug')
    assert (levels - 4.0).min() > -1e-6, 'on the q3 plug no level falls below its setpoint'


@pytest.mark.parametrize('formulation', ['qp', 'ipopt'])
def test_flows_settle_at_the_plug_about_63_min_after_it(formulation, qp_runs, ipopt_runs):
    run = qp_runs['q3'] if formulation == 'qp' else ipopt_runs['q3']
    settling = settling_minutes_after_plug(run, 3500.0)
    assert settling == pytest.approx(REFERENCE_SETTLING_MIN, abs=1.0), \
        f'{formulation}: flows within 10 kg/min of 3500 from {settling:.2f} min after the plug'


@pytest.mark.parametrize('case', sorted(CASES))
def test_qp_closed_loop_equals_ipopt(case, qp_runs, ipopt_runs):
    qp, ipopt = qp_runs[case], ipopt_runs[case]
    window = slice(PLUG_SAMPLE, PLUG_SAMPLE + WINDOW)
    assert all(r.success for r in ipopt.results), f'{case}: an IPOPT solve failed'
    assert_allclose(qp.levels_m[window], ipopt.levels_m, rtol=0, atol=1e-3,
                    err_msg=f'{case}: QP and IPOPT closed-loop levels differ (m)')
    assert_allclose(qp.flows_kg_min[window], ipopt.flows_kg_min, rtol=0, atol=1.0,
                    err_msg=f'{case}: QP and IPOPT closed-loop flows differ (kg/min)')


def test_q1_plug_moves_the_tpm_at_once_and_settles_at_the_plug(qp_runs):
    run = qp_runs['q1']
    first = run.flows_kg_min[PLUG_SAMPLE]
    assert first[1] == pytest.approx(2250.0, abs=1e-3), 'q1 at its plug maximum'
    assert first[0] < 4500.0 - 100.0, 'the TPM (q0) moves in the plug sample itself'
    assert_allclose(run.flows_kg_min[-1], 2250.0, rtol=0, atol=10.0,
                    err_msg='flows at the q1 plug 110 min after it')
