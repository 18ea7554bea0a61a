"""Disturbances the controllers do not see: parsing, leaks, noise, model area, src_tracking.

Truth: the analytic integral of eq. 23 with a leak, the mass balance, SIMC's formula with the
report's area (appendix B), and the steady state of a line at its bottleneck's capacity.
"""
import math

import numpy as np
from numpy.testing import assert_allclose
import pytest

from tank_plant.model import LevelNoise, LineParams, REPORT_TUNING_AREA_M2, TankLine
from tank_plant.scenario import (Conditions, Disturbances, load_scenario, parse_scenario,
                                 ScenarioError)
from tank_sim.closed_loop import simulate
from tank_src_controllers.structures import TankStation

PARAMS = LineParams()
CAP = 1000.0 * math.pi * 16.0
DT = 10.0 / 60.0


def scenario(*events, **extra):
    return parse_scenario(dict(extra, events=list(events)), PARAMS)


def test_flow_max_is_measured_by_default_and_unmeasured_on_request():
    s = scenario({'t_min': 10, 'kind': 'flow_max', 'target': 3, 'value': 3500},
                 {'t_min': 10, 'kind': 'flow_max', 'target': 1, 'value': 2250,
                  'measured': False},
                 {'t_min': 20, 'kind': 'leak', 'target': 2, 'value': 300})
    assert [e.measured for e in s.events] == [True, False, True]
    conditions, disturbances = Conditions.nominal(PARAMS), Disturbances.nominal(PARAMS)
    for e in s.events:
        conditions, disturbances = conditions.apply(e), disturbances.apply(e)
    assert conditions.flow_maxima == (9000.0, 9000.0, 9000.0, 3500.0), 'only the measured plug'
    assert disturbances.flow_maxima == (9000.0, 2250.0, 9000.0, 3500.0), 'the plant: both'
    assert disturbances.leaks_kg_min == (0.0, 300.0, 0.0)
    assert all(not e.measured for e in s.unmeasured().events if e.kind == 'flow_max')


@pytest.mark.parametrize('entry, words', [
    ({'t_min': 1, 'kind': 'flow_max', 'target': 1, 'value': 1, 'measured': 'no'}, 'true or false'),
    ({'t_min': 1, 'kind': 'leak', 'target': 4, 'value': 1}, 'tank 4 outside'),
    ({'t_min': 1, 'kind': 'leak', 'target': 1, 'value': -1}, 'negative leak -1.0'),
    ({'t_min': 1, 'kind': 'leak', 'target': 1, 'value': 1, 'measured': True}, 'only a flow_max'),
])
def test_bad_disturbance_entries_are_refused(entry, words):
    with pytest.raises(ScenarioError, match=words):
        scenario(entry)


def test_bad_options_are_refused():
    with pytest.raises(ScenarioError, match='noise_m'):
        scenario(noise_m=-0.1)
    with pytest.raises(ScenarioError, match='model_area_m2'):
        scenario().with_options(model_area_m2=0.0)


def test_leak_follows_the_analytic_integral_and_conserves_mass():
    """Constant flows and leak: h(t) = h0 + (q_in - q_out - l) t / (rho A); then dry."""
    line = TankLine(PARAMS)
    line.set_leak(2, 600.0)
    flows = [4500.0] * 4
    for k in range(30):
        line.step(flows, DT)
    t = 30 * DT
    assert_allclose(line.levels_m, [4.0, 4.0 - 600.0 * t / CAP, 4.0], rtol=0, atol=1e-12)
    assert_allclose(line.total_leaked_kg, [0.0, 600.0 * t, 0.0], rtol=1e-12)
    # Run tank 2 dry: its leak takes the inflow first, the outlet passes the rest.
    line = TankLine(PARAMS, [4.0, 0.01, 4.0])
    line.set_leak(2, 600.0)
    m0, q_in, q_out = line.mass_kg(), 0.0, 0.0
    for k in range(60):
        r = line.step(flows, DT)
        q_in += r.applied_flows_kg_min[0] * DT
        q_out += r.applied_flows_kg_min[3] * DT
    assert line.levels_m[1] == 0.0
    assert_allclose(r.applied_flows_kg_min[2], 4500.0 - 600.0, rtol=1e-12,
                    err_msg='dry tank 2 passes its inflow minus the leak')
    assert_allclose(q_in - q_out - sum(line.total_leaked_kg) - sum(line.total_overflow_kg),
                    line.mass_kg() - m0, rtol=0, atol=1e-6, err_msg='mass balance with a leak')


@pytest.mark.parametrize('structure', ['src', 'src_bias', 'src_tracking'])
def test_steady_state_under_a_leak(structure):
    """A leak l out of tank 2: at steady state q2 = q1 - l, levels at setpoint (PI: no
    offset), and the whole run balances: inflow = outflow + leaked + stored."""
    s = load_scenario('q3_plug_leak', PARAMS)
    r = simulate(PARAMS, structure, s, 300.0)
    q = np.array(r.flows[-1])
    assert_allclose(r.final_levels, [4.0] * 3, atol=2e-3, err_msg=f'{structure}: offset')
    assert_allclose(q[3], 3500.0, atol=1.0, err_msg='q3 at the plug')
    assert_allclose(q[1] - q[2], 300.0, atol=1.0, err_msg='tank 2 loses the leak')
    flows = np.array(r.flows)
    stored = sum(CAP * (r.final_levels[i] - 4.0) for i in range(3))
    assert_allclose((flows[:, 0].sum() - flows[:, 3].sum()) * DT - sum(r.leaked_kg), stored,
                    atol=1e-6 * flows[:, 0].sum() * DT)


def test_noise_is_a_pure_function_of_seed_sample_and_tank():
    a, b, c = LevelNoise(0.01, 7), LevelNoise(0.01, 7), LevelNoise(0.01, 8)
    assert a.errors_m(12, 3) == b.errors_m(12, 3)
    assert a.errors_m(12, 3) != c.errors_m(12, 3) and a.errors_m(12, 3) != a.errors_m(13, 3)
    draws = np.array([a.errors_m(k, 3) for k in range(4000)])
    assert_allclose(draws.std(), 0.01, rtol=0.05, err_msg='sigma')
    assert abs(draws.mean()) < 4 * 0.01 / math.sqrt(draws.size)
    assert a.measure([7.999, 0.0, 4.0], [8.0] * 3, 5) == [
        min(max(h + e, 0.0), 8.0) for h, e in zip([7.999, 0.0, 4.0], a.errors_m(5, 3))]
    runs = [simulate(PARAMS, 'src_tracking', load_scenario('q3_plug_noise', PARAMS), 30.0)
            for _ in range(2)]
    assert runs[0].measured_levels == runs[1].measured_levels != runs[0].levels
    assert runs[0].flows == runs[1].flows, 'the same seed gives the same run'


def test_model_area_tunes_the_controllers_only():
    """The report's Kc = -rho A / tau_c = -1.84e4 with A = 55.2655 m^2 (eq. 49); with the
    plant's 50.27 m^2 it is -1.68e4. The plant keeps its own area."""
    params = LineParams().with_model_area(REPORT_TUNING_AREA_M2)
    assert params.areas_m2 == PARAMS.areas_m2
    assert_allclose(TankStation(1, params.model_line()).kc, -1000 * 55.2655 / 3.0, rtol=1e-12)
    assert round(TankStation(1, params.model_line()).kc, -2) == -18400.0
    assert round(TankStation(1, PARAMS).kc, -2) == -16800.0
    assert_allclose(REPORT_TUNING_AREA_M2 - math.pi * 16.0, 5.0, atol=1e-4,
                    err_msg='the report\'s area is the true one plus 5 m^2')
    assert LineParams.from_parameters(params.parameters()) == params


def test_src_tracking_moves_the_tpm_within_two_samples_of_an_unmeasured_plug():
    """The valve feedback reveals the plug: q0 moves within 2 samples; the line settles at
    the bottleneck's capacity (every flow 3500 kg/min) with the levels at setpoint, and the
    conditions never carried the plug."""
    s = load_scenario('q3_plug', PARAMS).unmeasured()
    r = simulate(PARAMS, 'src_tracking', s, 300.0)
    k_plug = round(10.0 / DT)
    assert all(q == 9000.0 for q in r.flow_maxima[k_plug - 1])
    assert r.flow_maxima[k_plug][3] == 3500.0, 'the plant has the plug'
    moved = next(k for k in range(k_plug, len(r)) if abs(r.flows[k][0] - 4500.0) > 1.0)
    assert moved - k_plug <= 2, f'TPM moved {moved - k_plug} samples after the plug'
    assert_allclose(r.flows[-1], [3500.0] * 4, atol=1e-3, err_msg='not at the capacity')
    assert_allclose(r.final_levels, [4.0] * 3, atol=1e-4)
    assert max(abs(h - 4.0) for row in r.levels for h in row) < 0.1
