"""The offset-free MPC (tank_mpc.offset_free, tank_mpc.estimator) on what it is not told.

Truth: physics, not the controller. At a steady state every level is constant, so each tank's
inflow equals its outflow plus its leak (eq. 23 with the leak): behind an unmeasured plug of
capacity c in pipe j every flow downstream of the leaks runs at c and every flow upstream at
c plus the leaks between; the line's mass changes by what came in minus what left, leaked
and overflowed; a constant leak integrates to rate x time. The report's MPC is the reference
for the known plug (tests/test_mpc_closed_loop.py): the estimator must leave it unchanged, bit
for bit. The closed loops are tank_sim.closed_loop's (in-process, the nodes' protocol).

Tolerances are stated at each assertion; horizons are shortened (N = 120, 20 min) where a
test needs a long run (the leak's steady state), which the offset-free argument does not
depend on; the unmeasured plug runs with the report's N = 360.
"""
from dataclasses import replace
import json
import math

import numpy as np
from numpy.testing import assert_allclose
import pytest

from mpc_runs import run_mpc
from tank_mpc import LineMpc, MpcSettings
from tank_mpc.estimator import CapacityEstimate, DisturbanceKalmanFilter
from tank_mpc.offset_free import OffsetFreeMpc
from tank_plant.model import LineParams, REPORT_TUNING_AREA_M2, TankLine
from tank_plant.scenario import load_scenario, parse_scenario
from tank_sim.closed_loop import simulate
from tank_sim.metrics import compute_metrics

#: Offset-free MPC closed-loop runs (a minute here): the full suite only.
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group('test_mpc_offset_free')]

PARAMS = LineParams()                       # A = pi 4^2 m^2, 3 tanks, 8 m high
CAP = PARAMS.capacities_kg_per_m[0]         # rho A [kg/m]
DT = 10.0 / 60.0
PLUG_T_MIN = 10.0
#: Reference of the report's known q3 plug (tests/test_mpc_closed_loop.py).
REFERENCE_MAX_DEVIATION_Q3 = [0.0024, 0.0061, 0.025]
SHORT = dict(horizon_steps=120)


def run(scenario, minutes, **settings):
    """The MPC alone (no fallback) on ``scenario``, modelling with the scenario's area."""
    model = PARAMS.with_model_area(scenario.model_area_m2).model_line()
    mpc = LineMpc(model, MpcSettings(**settings))
    return simulate(PARAMS, 'mpc', scenario, minutes, mpc=mpc, fallback_structure=None)


def leak_scenario(value=300.0, tank=2, plug=None):
    events = [{'t_min': PLUG_T_MIN, 'kind': 'leak', 'target': tank, 'value': value}]
    if plug is not None:
        events.append({'t_min': 60.0, 'kind': 'flow_max', 'target': plug[0], 'value': plug[1],
                       'measured': False})
    return parse_scenario({'name': 'leak', 'events': events}, PARAMS)


def assert_mass_balance(record):
    """Initial mass + in - out - leaked - overflow = final mass (plant areas) [kg]."""
    flows = np.array(record.flows)
    inflow, outflow = flows[:, 0].sum() * DT, flows[:, -1].sum() * DT
    start = np.dot(record.levels[0], PARAMS.capacities_kg_per_m)
    end = np.dot(record.final_levels, PARAMS.capacities_kg_per_m)
    lost = sum(record.leaked_kg) + sum(record.overflow_kg)
    assert_allclose(end, start + inflow - outflow - lost, rtol=1e-12, atol=1e-6,
                    err_msg='the line does not conserve mass (kg)')


# --- the unmeasured plug ---------------------------------------------------------------------

@pytest.fixture(scope='module')
def unmeasured_q3():
    return run(load_scenario('q3_plug', PARAMS).unmeasured(), 150.0)


def test_an_unmeasured_plug_moves_the_tpm_within_two_samples(unmeasured_q3):
    r = unmeasured_q3
    plug = r.t_min.index(PLUG_T_MIN)
    # The controller was not told: the conditions' maximum never changed...
    assert r.mpc_results[plug].flow_bounds_kg_min[3] == PARAMS.q_max_kg_min
    assert all(res.estimate.capacities_kg_min[3] > 3500.0 for res in r.mpc_results[:plug + 1])
    # ...the valve feedback of the plug sample revealed it, one sample later.
    assert r.mpc_results[plug + 1].flow_bounds_kg_min[3] == 3500.0, \
        'the delivered 3500 kg/min against a 4500 setpoint did not reveal the capacity'
    response = compute_metrics(r)['tpm_response_min']
    assert response is not None and response <= 2 * DT + 1e-9, \
        f'the TPM moved {response} min after the unmeasured plug (limit: 2 samples)'
    # One sample late costs at most one sample of the surplus in tank 3 over the report's
    # known plug: (4500 - 3500) dt / (rho A) on top of the reference deviation.
    late = (4500.0 - 3500.0) * DT / CAP
    dev = compute_metrics(r)['max_abs_level_dev_m']
    assert np.all(np.array(dev) <= np.array(REFERENCE_MAX_DEVIATION_Q3) + late + 1e-4), dev
    assert_mass_balance(r)


def test_an_unmeasured_plug_settles_at_setpoint_and_the_bottleneck_capacity(unmeasured_q3):
    r = unmeasured_q3
    # Steady state: constant levels need q_0 = q_1 = q_2 = q_3 = the plant's q3 maximum.
    assert_allclose(np.array(r.flows[-60:]), 3500.0, rtol=0, atol=3.0,
                    err_msg='last 10 min: flows not at the bottleneck capacity (kg/min)')
    assert_allclose(r.final_levels, [4.0] * 3, rtol=0, atol=1e-3,
                    err_msg='levels not back at their setpoints 140 min after the plug (m)')
    last = r.mpc_results[-1]
    assert last.estimate.capacities_kg_min[3] == pytest.approx(3500.0, abs=2.0 * 2), \
        'the estimated capacity is not the plug (within two probe steps)'
    assert_allclose(last.estimate.disturbances_kg_min, 0.0, rtol=0, atol=1e-6,
                    err_msg='a plug seen through the valve feedback is no disturbance')


def test_the_known_plug_is_the_reports_mpc_bit_for_bit():
    # Measured plug, no leak, the plant's areas: the innovation is exactly zero, so the
    # estimator changes nothing (the report's figures hold: tests/test_mpc_closed_loop.py).
    runs = {}
    for offset_free in (True, False):
        mpc = LineMpc(PARAMS, MpcSettings(horizon_steps=60, offset_free=offset_free))
        runs[offset_free] = run_mpc(mpc, 30.0, changes=[(3, 3500.0, PLUG_T_MIN)])
    assert_allclose(runs[True].applied_kg_min, runs[False].applied_kg_min, rtol=0, atol=0)
    assert_allclose(runs[True].levels_m, runs[False].levels_m, rtol=0, atol=0)
    estimates = [r.estimate for r in runs[True].results]
    assert all(np.all(e.innovation_m == 0.0) and np.all(e.disturbances_kg_min == 0.0)
               for e in estimates)
    assert all(np.all(np.isinf(e.capacities_kg_min)) for e in estimates), \
        'a measured plug never leaves a flow short of its setpoint'


# --- leaks and model error: zero steady-state offset -----------------------------------------

def test_a_leak_and_an_unmeasured_plug_settle_where_physics_says():
    # 300 kg/min out of tank 2 from 10 min, q3 plugged to 3500 (unmeasured) from 60 min.
    r = run(leak_scenario(300.0, 2, plug=(3, 3500.0)), 250.0, **SHORT)
    flows = np.array(r.flows[-30:])
    # Steady state: q2 = q3 = 3500 (the plug), q0 = q1 = 3500 + the leak in tank 2.
    assert_allclose(flows, np.tile([3800.0, 3800.0, 3500.0, 3500.0], (30, 1)), rtol=0,
                    atol=2.0, err_msg='last 5 min: flows not at the leaky line\'s steady state')
    assert_allclose(r.final_levels, [4.0] * 3, rtol=0, atol=1e-3,
                    err_msg='a constant leak left a level offset (m)')
    assert_allclose(r.mpc_results[-1].estimate.disturbances_kg_min, [0.0, 300.0, 0.0],
                    rtol=0, atol=1.0, err_msg='the estimated disturbance is not the leak')
    assert_allclose(r.leaked_kg, [0.0, 300.0 * (250.0 - PLUG_T_MIN), 0.0], rtol=1e-12,
                    atol=1e-6, err_msg='the leak is not rate x time (kg)')
    assert_mass_balance(r)


@pytest.mark.parametrize('offset_free', [True, False], ids=['offset-free', 'report MPC'])
def test_a_constant_leak_leaves_no_offset_only_with_the_estimator(offset_free):
    r = run(leak_scenario(300.0, 2), 250.0, offset_free=offset_free, **SHORT)
    offset = np.abs(np.array(r.final_levels) - 4.0).max()
    if offset_free:
        assert offset < 1e-3, f'offset-free MPC: {offset:.2e} m level offset under a leak'
        # Physics: the TPM keeps the inlet at its setpoint, the leak leaves the line.
        assert_allclose(r.flows[-1], [4500.0, 4500.0, 4200.0, 4200.0], rtol=0, atol=2.0)
    else:
        # The check above can fail: without the disturbance model the report's MPC holds a
        # standing offset (about 0.1 m in tank 2).
        assert offset > 0.05, f'the report\'s MPC had only {offset:.2e} m offset'


def test_model_error_leaves_no_offset():
    # The controller models the report's 55.27 m^2 tanks; the plant's have 50.27 m^2 (10 %).
    scenario = load_scenario('q3_plug_model_error', PARAMS).unmeasured()
    assert scenario.model_area_m2 == REPORT_TUNING_AREA_M2
    r = run(scenario, 150.0)
    assert r.mpc_results[-1].estimate is not None
    assert_allclose(r.final_levels, [4.0] * 3, rtol=0, atol=1e-3,
                    err_msg='model error left a level offset (m)')
    assert_allclose(np.array(r.flows[-60:]), 3500.0, rtol=0, atol=3.0,
                    err_msg='flows not at the bottleneck capacity under model error')
    assert compute_metrics(r)['tpm_response_min'] <= 2 * DT + 1e-9
    assert_mass_balance(r)


# --- noise ------------------------------------------------------------------------------------

def test_noise_no_overflow_and_bounded_flow_variation():
    noisy = load_scenario('q3_plug_noise', PARAMS).unmeasured()      # sigma 0.01 m, seed 1
    runs = {'noise-free': run(replace(noisy, noise_m=0.0), 120.0, **SHORT),
            'sigma 0.01 m': run(noisy, 120.0, **SHORT)}
    metrics = {name: compute_metrics(r) for name, r in runs.items()}
    for name, m in metrics.items():
        print(f"{name}: flow total variation {np.round(m['flow_total_variation'], 0)} kg/min "
              f"(sum {sum(m['flow_total_variation']):.0f}), max level deviation "
              f"{np.round(m['max_abs_level_dev_m'], 4)} m")
    m = metrics['sigma 0.01 m']
    assert not m['overflow_events'] and not m['dry_events'], m['overflow_events']
    assert max(m['max_abs_level_dev_m']) < 0.05, m['max_abs_level_dev_m']
    clean, rough = (sum(metrics[k]['flow_total_variation']) for k in metrics)
    # Noise-free, each flow moves about 1000 kg/min in all (4500 -> 3500); the filter keeps
    # the noise's share below as much again.
    assert rough < 2.0 * clean, f'total variation {rough:.0f} with noise, {clean:.0f} without'
    assert_mass_balance(runs['sigma 0.01 m'])


# --- both formulations, one estimator ---------------------------------------------------------

def test_both_formulations_agree_behind_the_estimator():
    runs = {}
    for formulation in ('qp', 'ipopt'):
        runs[formulation] = run(load_scenario('q3_plug', PARAMS).unmeasured(), 30.0,
                                formulation=formulation, horizon_steps=60, time_budget_s=30.0)
    qp, nlp = runs['qp'], runs['ipopt']
    assert_allclose(qp.levels, nlp.levels, rtol=0, atol=1e-3,
                    err_msg='QP and IPOPT closed loops differ (m)')
    assert_allclose(qp.flows, nlp.flows, rtol=0, atol=1.0,
                    err_msg='QP and IPOPT closed loops differ (kg/min)')
    for r in (qp, nlp):
        assert r.mpc_results[int(PLUG_T_MIN / DT) + 1].flow_bounds_kg_min[3] == 3500.0


@pytest.mark.parametrize('formulation', ['qp', 'ipopt'])
def test_the_prediction_carries_the_disturbance(formulation):
    d = np.array([50.0, 300.0, -20.0])
    mpc = LineMpc(PARAMS, MpcSettings(formulation=formulation, horizon_steps=30))
    r = mpc.step([4.0, 3.9, 4.1], [4500.0] * 4, [9000.0] * 4, 4500.0, [4.0] * 3,
                 disturbance_kg_min=d)
    assert r.success, r.status
    q, h = r.planned_flows_kg_min, r.planned_levels_m
    # Each predicted interval: h_{k+1} - h_k = dt (q_{i-1} - q_i - d_i) / (rho A_i).
    assert_allclose(np.diff(h, axis=0), DT * (q[:, :-1] - q[:, 1:] - d) / CAP, rtol=0,
                    atol=1e-9, err_msg='the prediction ignores the disturbance (m)')
    # u_s: the throughput whose steady state (q_j = u_s - D_j) fits under every maximum.
    assert r.flow_setpoint_kg_min == 4500.0


# --- the estimator's parts --------------------------------------------------------------------

def test_the_kalman_filter_finds_a_leak_from_levels_and_flows():
    plant = TankLine(PARAMS)
    plant.set_leak(2, 250.0)
    kf = DisturbanceKalmanFilter(PARAMS, DT, 0.01, 1e-3, 2.0, 200.0)
    flows = [4500.0, 4600.0, 4400.0, 4500.0]
    kf.update(plant.levels_m, flows)
    for _ in range(360):                            # 60 min of open loop
        applied = plant.step(flows, DT).applied_flows_kg_min
        kf.update(plant.levels_m, applied)
    assert_allclose(kf.z[3:], [0.0, 250.0, 0.0], rtol=0, atol=1.0,
                    err_msg='estimated disturbance is not the leak (kg/min)')
    assert_allclose(kf.z[:3], plant.levels_m, rtol=0, atol=1e-4,
                    err_msg='estimated levels are not the levels (m)')
    p_before = kf.p.copy()
    kf.update(plant.levels_m, applied)
    assert_allclose(kf.p, p_before, rtol=1e-3, atol=0,
                    err_msg='the covariance has not converged to its steady state in an hour')


def test_capacity_estimate_reveals_holds_probes_and_forgets():
    est = CapacityEstimate(3, DT, tolerance_kg_min=1.0, hold_min=1.0, probe_rate_kg_min2=12.0,
                           dry_level_m=0.05)
    levels = np.full(3, 4.0)
    asked = np.array([4500.0, 4500.0, 4500.0, 4500.0])
    caps = est.update(None, asked, levels)
    assert np.all(np.isinf(caps)), 'nothing asked, nothing revealed'
    caps = est.update(asked, [4500.0, 4500.0, 4500.0, 3500.0], levels)
    assert caps.tolist()[:3] == [math.inf] * 3 and caps[3] == 3500.0
    assert np.isinf(est.update(asked, [4500.0, 4499.5, 4500.0, 4500.0], levels)[1]), \
        'a shortfall within the tolerance is no evidence'
    est.reset()
    est.update(asked, [4500.0, 4500.0, 4500.0, 3500.0], levels)
    held = [est.update(np.array([3500.0] * 4), [3500.0] * 4, levels)[3] for _ in range(8)]
    # Hold 1 min = 6 samples at 3500, then +12 kg/min/min * dt = 2 kg/min per sample.
    assert_allclose(held, [3500.0] * 6 + [3502.0, 3504.0], rtol=0, atol=1e-9)
    # The probe is short again: confirmed at what was delivered.
    assert est.update(np.array([3500.0] * 3 + [3504.0]), [3500.0] * 4, levels)[3] == 3500.0
    # The plug cleared: more than the evidence was delivered, the estimate is dropped.
    assert np.isinf(est.update(np.array([3500.0] * 3 + [3502.0]),
                               [3500.0] * 3 + [3502.0], levels)[3])
    # An empty tank 2 cannot deliver its outflow q_2: that is no plug.
    dry = est.update(asked, [4500.0, 4500.0, 3000.0, 4500.0], np.array([4.0, 0.0, 4.0]))
    assert np.isinf(dry[2])


def test_a_checkpoint_continues_the_estimator_exactly():
    scenario = leak_scenario(300.0, 2, plug=(3, 3500.0))
    settings = MpcSettings(horizon_steps=30)
    original = OffsetFreeMpc(LineMpc(PARAMS, settings))
    plant = TankLine(PARAMS)
    plant.set_leak(2, 300.0)
    plant.set_flow_maximum(3, 3500.0)
    applied = PARAMS.nominal_flows()
    inputs = []
    for _ in range(20):
        inputs.append((list(plant.levels_m), list(applied)))
        r = original.step(plant.levels_m, applied, [9000.0] * 4, 4500.0, [4.0] * 3)
        applied = plant.step(r.flows_kg_min, DT).applied_flows_kg_min
    saved = json.loads(json.dumps(original.state()))
    resumed = OffsetFreeMpc(LineMpc(PARAMS, settings))
    resumed.restore(saved)
    args = (plant.levels_m, applied, [9000.0] * 4, 4500.0, [4.0] * 3)
    a, b = original.step(*args), resumed.step(*args)
    assert a.flows_kg_min == b.flows_kg_min
    assert_allclose(a.estimate.disturbances_kg_min, b.estimate.disturbances_kg_min, rtol=0,
                    atol=0)
    assert a.estimate.capacities_kg_min[3] == 3500.0 == b.estimate.capacities_kg_min[3]
    assert scenario.has_unmeasured


def test_bad_input_leaves_the_estimator_untouched():
    mpc = OffsetFreeMpc(LineMpc(PARAMS, MpcSettings(horizon_steps=30)))
    mpc.step([4.0] * 3, [4500.0] * 4, [9000.0] * 4, 4500.0, [4.0] * 3)
    before = json.dumps(mpc.state())
    # (A NaN reading is a lost transmitter, which the estimator handles: tests/test_core_
    # sensors.py; an infinite one is a bad input.)
    with pytest.raises(ValueError, match='levels_m must be finite'):
        mpc.step([4.0, math.inf, 4.0], [4500.0] * 4, [9000.0] * 4, 4500.0, [4.0] * 3)
    assert json.dumps(mpc.state()) == before
