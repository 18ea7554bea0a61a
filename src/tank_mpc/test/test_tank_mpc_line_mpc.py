"""LineMpc interface on a short horizon: input checks, both formulations agree, warm start."""
import math

from numpy.testing import assert_allclose
import pytest

from tank_mpc import LineMpc, MpcSettings
from tank_plant.model import LineParams

SHORT = dict(horizon_steps=30)          # 5 min horizon: fast to build and solve
NOMINAL = dict(levels_m=[4.0] * 3, prev_flows_kg_min=[4500.0] * 4,
               flow_maxima_kg_min=[9000.0] * 4, tpm_setpoint_kg_min=4500.0,
               level_setpoints_m=[4.0] * 3)


@pytest.fixture(scope='module')
def qp_mpc():
    return LineMpc(LineParams(), MpcSettings(**SHORT))


@pytest.mark.parametrize('field, value, message', [
    ('levels_m', [4.0] * 2, 'levels_m needs 3 values'),
    ('prev_flows_kg_min', [4500.0] * 3, 'prev_flows_kg_min needs 4 values'),
    ('flow_maxima_kg_min', [[9000.0] * 4],
     r'flow_maxima_kg_min needs 4 values, got shape \(1, 4\)'),
    ('level_setpoints_m', [4.0, 4.0, float('nan')], 'level_setpoints_m must be finite'),
    ('levels_m', ['a', 'b', 'c'], 'levels_m must be numbers'),
    ('flow_maxima_kg_min', [9000.0, 9000.0, 9000.0, 9500.0], 'must lie in 0.0..9000.0'),
    ('tpm_setpoint_kg_min', -1.0, 'tpm_setpoint_kg_min must lie in'),
])
def test_inputs_are_checked(qp_mpc, field, value, message):
    kwargs = dict(NOMINAL, **{field: value})
    with pytest.raises(ValueError, match=message):
        qp_mpc.step(**kwargs)


def test_nominal_steady_state_is_held(qp_mpc):
    qp_mpc.reset()
    result = qp_mpc.step(**NOMINAL)
    assert result.success, result.status
    assert not result.fallback_used and not result.failed
    assert_allclose(result.flows_kg_min, [4500.0] * 4, rtol=0, atol=1e-3,
                    err_msg='at the nominal point the MPC must not move the flows')
    assert result.cost == pytest.approx(0.0, abs=1e-3)
    assert result.iterations > 0 and result.solve_time_s > 0


@pytest.mark.parametrize('n_tanks', [1, 2, 4])
def test_formulations_agree_for_any_number_of_tanks(n_tanks):
    params = LineParams(n_tanks=n_tanks)
    plug = [9000.0] * n_tanks + [3500.0]
    args = dict(levels_m=[4.0 + 0.1 * i for i in range(n_tanks)],
                prev_flows_kg_min=[4500.0] * (n_tanks + 1), flow_maxima_kg_min=plug,
                tpm_setpoint_kg_min=4500.0, level_setpoints_m=[4.0] * n_tanks)
    results = {f: LineMpc(params, MpcSettings(formulation=f, **SHORT)).step(**args)
               for f in ('ipopt', 'qp')}
    for name, r in results.items():
        assert r.success, f'{name}: {r.status}'
    # The move applied now agrees to 0.01 kg/min; the plan's tail, where a bound is only
    # weakly active (tiny multipliers), to the interior-point tolerances (0.2 kg/min).
    assert_allclose(results['qp'].flows_kg_min, results['ipopt'].flows_kg_min, rtol=0,
                    atol=0.01, err_msg='QP and collocation NLP first moves differ (kg/min)')
    assert_allclose(results['qp'].planned_flows_kg_min, results['ipopt'].planned_flows_kg_min,
                    rtol=0, atol=0.2, err_msg='QP and collocation NLP plans differ (kg/min)')
    assert_allclose(results['qp'].planned_levels_m, results['ipopt'].planned_levels_m,
                    rtol=0, atol=1e-6, err_msg='QP and collocation NLP level predictions differ')
    assert math.isclose(results['qp'].cost, results['ipopt'].cost, rel_tol=1e-5), \
        'the two formulations report different optimal costs'
    assert results['qp'].flow_setpoint_kg_min == 3500.0


def test_qp_warm_start_plan_is_shifted_and_reset_forgets():
    # hpipm's interior point gains nothing from a primal guess (tank_mpc.qp), so the default
    # keeps none; told to warm start, it gets the previous plan shifted by one sample.
    mpc = LineMpc(LineParams(), MpcSettings(solver_options={'hpipm': {'warm_start': 1}},
                                            **SHORT))
    first = mpc.step(**dict(NOMINAL, flow_maxima_kg_min=[9000.0] * 3 + [3500.0]))
    guess = mpc.formulation._guess
    assert guess is not None
    assert_allclose(guess[0][:-1], first.planned_flows_kg_min[1:], rtol=0, atol=0,
                    err_msg='warm start is not the previous plan shifted by one sample')
    second = mpc.step(**dict(NOMINAL, flow_maxima_kg_min=[9000.0] * 3 + [3500.0],
                             levels_m=list(first.planned_levels_m[1]),
                             prev_flows_kg_min=first.flows_kg_min))
    assert second.success, second.status
    mpc.reset()
    assert mpc.formulation._guess is None and mpc.consecutive_failures == 0


def test_ipopt_warm_start_needs_fewer_iterations():
    mpc = LineMpc(LineParams(), MpcSettings(formulation='ipopt', **SHORT))
    plugged = dict(NOMINAL, flow_maxima_kg_min=[9000.0] * 3 + [3500.0])
    cold = mpc.step(**plugged)
    # The next sample from the predicted state: the shifted plan is nearly optimal.
    warm = mpc.step(**dict(plugged, levels_m=list(cold.planned_levels_m[1]),
                           prev_flows_kg_min=cold.flows_kg_min))
    assert cold.success and warm.success
    assert warm.iterations < cold.iterations, (cold.iterations, warm.iterations)
