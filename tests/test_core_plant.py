"""The tank-line plant model (tank_plant.model).

Source of truth: the mass balance of each tank, report eqs. 22-23,
``rho A_i dh_i/dt = q_{i-1} - q_i``, with piecewise-constant flows (so a level is linear in
time between limits), and the physical limits of docs/design.md §1: an empty tank cannot deliver
more than its inflow, a full tank overflows, both are reported. Expected values are worked
out by hand in each test.
"""
import math

import numpy as np
from numpy.testing import assert_allclose
import pytest

from tank_plant.model import DRY, LineParams, OVERFLOW, TankLine

RHO = 1000.0
AREA = math.pi * 4.0 ** 2
CAP = RHO * AREA                      # kg per metre of level, 50265.5 kg/m
DT = 10.0 / 60.0                      # 10 s in minutes


# ----------------------------------------------------------------------------------------
# Exact integration
# ----------------------------------------------------------------------------------------

@pytest.mark.parametrize('h0, flows, dt', [
    ([4.0, 3.0, 5.0], [5000.0, 4000.0, 4600.0, 3000.0], DT),
    ([4.0, 4.0, 4.0], [4500.0, 4500.0, 4500.0, 4500.0], DT),     # nominal: steady
    ([1.0, 7.0, 2.0], [0.0, 9000.0, 0.0, 9000.0], 0.05),
    ([4.0, 4.0, 4.0], [6000.0, 2250.0, 4500.0, 3500.0], 2.0),
])
def test_one_step_is_h0_plus_net_flow_dt_over_rho_a(h0, flows, dt):
    plant = TankLine(LineParams(), h0)
    result = plant.step(flows, dt)
    expected = [h0[i] + (flows[i] - flows[i + 1]) * dt / (RHO * AREA) for i in range(3)]
    assert_allclose(plant.levels_m, expected, rtol=1e-13, atol=1e-13,
                    err_msg='level after one step is not h0 + (q_in - q_out) dt / (rho A)')
    assert_allclose(result.applied_flows_kg_min, flows, rtol=1e-13,
                    err_msg='flows inside the limits must be delivered as asked')
    assert_allclose(result.overflow_kg, [0.0] * 3, rtol=0, atol=0, err_msg='no overflow')
    assert result.events == []
    assert_allclose(plant.t_min, dt, rtol=1e-15, err_msg='plant time')


def test_many_small_steps_equal_one_long_step():
    """Linear in time between limits: 60 steps of 10 s equal one step of 10 min."""
    flows = [5200.0, 4100.0, 4700.0, 3900.0]
    fine, coarse = TankLine(LineParams()), TankLine(LineParams())
    for _ in range(60):
        fine.step(flows, DT)
    coarse.step(flows, 10.0)
    assert_allclose(fine.levels_m, coarse.levels_m, rtol=1e-12,
                    err_msg='integration is not exact (fine and coarse steps differ)')


def test_different_areas_per_tank():
    params = LineParams(n_tanks=2, areas_m2=(10.0, 40.0))
    plant = TankLine(params, [4.0, 4.0])
    plant.step([5000.0, 3000.0, 1000.0], 1.0)
    # tank 1: +2000 kg/min / (1000 * 10) = +0.2 m; tank 2: +2000 / 40000 = +0.05 m
    assert_allclose(plant.levels_m, [4.2, 4.05], rtol=1e-13, err_msg='per-tank areas')


@pytest.mark.parametrize('n', [1, 3, 5])
def test_generic_n(n):
    params = LineParams(n_tanks=n)
    assert params.n_flows == n + 1
    plant = TankLine(params)
    assert_allclose(plant.levels_m, [4.0] * n, rtol=0, err_msg='nominal levels')
    flows = [4500.0 + 100.0 * j for j in range(n + 1)]          # each tank loses 100 kg/min
    plant.step(flows, 3.0)
    assert_allclose(plant.levels_m, [4.0 - 100.0 * 3.0 / CAP] * n, rtol=1e-13,
                    err_msg=f'one step for N = {n}')
    b = np.array(params.flow_to_level_rate())
    assert b.shape == (n, n + 1)
    expected_b = np.zeros((n, n + 1))
    for i in range(n):
        expected_b[i, i], expected_b[i, i + 1] = 1.0 / CAP, -1.0 / CAP
    assert_allclose(b, expected_b, rtol=1e-13, err_msg='dh/dt = B q (eq. 23)')
    with pytest.raises(ValueError):
        plant.step([4500.0] * n, DT)                             # N flows instead of N+1


# ----------------------------------------------------------------------------------------
# Mass balance, dry and full tanks
# ----------------------------------------------------------------------------------------

@pytest.mark.parametrize('seed', [0, 1, 2, 3])
def test_mass_balance_over_random_flows_with_dry_and_overflow_episodes(seed):
    """Per tank and per sample: inflow = outflow + accumulation + overflow (1e-9 relative).

    Small, fast tanks (areas 2-6 m^2, heights 1-3 m) and random setpoints in -500..9500
    kg/min with random plugs make the tanks run dry and overflow often.
    """
    rng = np.random.default_rng(seed)
    n = 3
    params = LineParams(n_tanks=n, areas_m2=tuple(rng.uniform(2.0, 6.0, n)),
                        heights_m=tuple(rng.uniform(1.0, 3.0, n)))
    caps = np.array(params.capacities_kg_per_m)
    heights = np.array(params.heights_m)
    plant = TankLine(params, list(rng.uniform(0.0, 1.0, n) * heights))
    dt = 0.5
    m0 = plant.mass_kg()
    total_in = total_out = total_spill = 0.0
    dry_steps = full_steps = 0
    n_events = {DRY: 0, OVERFLOW: 0}
    for _ in range(400):
        if rng.random() < 0.05:
            plant.set_flow_maximum(int(rng.integers(0, n + 1)), float(rng.uniform(0, 9000)))
        setpoints = list(rng.uniform(-500.0, 9500.0, n + 1))
        h_before = np.array(plant.levels_m)
        result = plant.step(setpoints, dt)
        h_after = np.array(plant.levels_m)
        q = np.array(result.applied_flows_kg_min)
        spill = np.array(result.overflow_kg)
        scale = 9000.0 * dt
        assert_allclose(q[:-1] * dt, q[1:] * dt + caps * (h_after - h_before) + spill,
                        rtol=1e-9, atol=1e-9 * scale,
                        err_msg='per-tank mass balance violated in one sample')
        assert np.all(h_after >= 0.0) and np.all(h_after <= heights), 'level out of the tank'
        assert np.all(spill >= 0.0), 'negative overflow'
        assert np.all(q >= 0.0) and np.all(q <= np.array(plant.flow_maxima_kg_min) + 1e-9), \
            'delivered flow outside 0..maximum'
        dry_steps += int(np.sum(h_after == 0.0))
        full_steps += int(np.sum(h_after == heights))
        for event in result.events:
            n_events[event.kind] += 1
        total_in += q[0] * dt
        total_out += q[-1] * dt
        total_spill += spill.sum()
    # The test is only meaningful if both limits were reached, repeatedly.
    assert dry_steps > 10 and full_steps > 10, (dry_steps, full_steps)
    assert n_events[DRY] > 2 and n_events[OVERFLOW] > 2, n_events
    assert_allclose(total_in, total_out + (plant.mass_kg() - m0) + total_spill, rtol=1e-9,
                    err_msg='mass balance of the whole run violated')
    assert_allclose(sum(plant.total_overflow_kg), total_spill, rtol=1e-12,
                    err_msg='total_overflow_kg is not the sum of the overflows')


def test_empty_tank_delivers_exactly_its_inflow():
    params = LineParams(n_tanks=2)
    plant = TankLine(params, [0.0, 4.0])
    result = plant.step([1000.0, 3000.0, 4500.0], 1.0)
    assert_allclose(result.applied_flows_kg_min, [1000.0, 1000.0, 4500.0], rtol=1e-13,
                    err_msg='dry tank 1 must pass on its inflow (1000), not its demand (3000)')
    assert_allclose(plant.levels_m, [0.0, 4.0 - 3500.0 / CAP], rtol=1e-13,
                    err_msg='tank 2 receives only what tank 1 delivered')
    assert [(e.tank, e.kind) for e in result.events] == [(1, DRY)]


def test_tank_running_dry_during_a_sample():
    """h0 = 0.1 m, in 1000, out 3000: empty after 0.1 CAP / 2000 min, then out = in."""
    plant = TankLine(LineParams(n_tanks=2), [0.1, 4.0])
    dt = 10.0
    result = plant.step([1000.0, 3000.0, 4500.0], dt)
    t_empty = 0.1 * CAP / 2000.0                              # 2.513 min
    mean_out = (3000.0 * t_empty + 1000.0 * (dt - t_empty)) / dt
    assert_allclose(result.applied_flows_kg_min[1], mean_out, rtol=1e-12,
                    err_msg='mean outflow of a tank that empties during the sample')
    assert result.applied_flows_kg_min[1] <= 3000.0
    assert_allclose(plant.levels_m, [0.0, 4.0 + (mean_out - 4500.0) * dt / CAP], rtol=1e-12,
                    err_msg='levels after a dry episode')
    assert [(e.tank, e.kind, e.t_min) for e in result.events] == [(1, DRY, 0.0)]


def test_full_tank_overflows_and_reports_once_with_its_index():
    params = LineParams(n_tanks=3)
    plant = TankLine(params, [4.0, 7.99, 4.0])
    # tank 2: in 9000, out 1000 -> room 0.01 m = 0.01 CAP kg, the rest overflows.
    first = plant.step([9000.0, 9000.0, 1000.0, 9000.0], 1.0)
    assert_allclose(first.overflow_kg, [0.0, 8000.0 - 0.01 * CAP, 0.0], rtol=1e-9,
                    err_msg='overflow of the filling tank')
    assert_allclose(plant.levels_m[1], 8.0, rtol=0, atol=0, err_msg='full tank level')
    assert [(e.tank, e.kind, e.t_min) for e in first.events] == [(2, OVERFLOW, 0.0)]
    # Still overflowing: no new event; all the surplus leaves as overflow.
    for k in range(3):
        again = plant.step([9000.0, 9000.0, 1000.0, 9000.0], 1.0)
        assert again.events == [], 'an ongoing overflow was reported again'
        assert_allclose(again.overflow_kg[1], 8000.0, rtol=1e-12, err_msg='ongoing overflow')
    assert_allclose(plant.total_overflow_kg[1], 8000.0 * 4 - 0.01 * CAP, rtol=1e-9,
                    err_msg='total overflow of tank 2')
    # It drains, then overflows again: a new episode, a new event at its sample.
    plant.step([0.0, 0.0, 9000.0, 9000.0], 1.0)
    refill = plant.step([9000.0, 9000.0, 0.0, 9000.0], 2.0)
    assert [(e.tank, e.kind, e.t_min) for e in refill.events] == [(2, OVERFLOW, 5.0)]


def test_full_tank_passes_no_surplus_downstream():
    plant = TankLine(LineParams(n_tanks=2), [8.0, 4.0])
    result = plant.step([6000.0, 2000.0, 2000.0], 1.0)
    assert_allclose(result.applied_flows_kg_min, [6000.0, 2000.0, 2000.0], rtol=1e-13,
                    err_msg='overflow must not go downstream')
    assert_allclose(plant.levels_m, [8.0, 4.0], rtol=1e-13, err_msg='levels')
    assert_allclose(result.overflow_kg, [4000.0, 0.0], rtol=1e-13, err_msg='overflow')


# ----------------------------------------------------------------------------------------
# Flow limits
# ----------------------------------------------------------------------------------------

def test_flows_are_clipped_to_their_maxima():
    plant = TankLine(LineParams())
    plant.set_flow_maximum(3, 3500.0)                 # the report's q3 plug
    plant.set_flow_maximum(1, 2250.0)                 # the report's q1 plug
    result = plant.step([9500.0, 4500.0, -10.0, 4500.0], DT)
    # q0 above the pipe's 9000, q1 above its plug, q2 below 0, q3 above its plug
    assert_allclose(result.applied_flows_kg_min, [9000.0, 2250.0, 0.0, 3500.0], rtol=1e-13,
                    err_msg='setpoints not clipped to [0, maximum]')
    assert_allclose(plant.clip_flows([100.0, 100.0, 100.0, 100.0]), [100.0] * 4, rtol=0,
                    err_msg='flows inside the limits are not changed')
    plant.set_flow_maximum(3, 9000.0)                 # plug cleared
    assert_allclose(plant.clip_flows([0.0, 0.0, 0.0, 8000.0])[3], 8000.0, rtol=0,
                    err_msg='restored maximum')


# ----------------------------------------------------------------------------------------
# Bad arguments
# ----------------------------------------------------------------------------------------

@pytest.mark.parametrize('kwargs', [
    dict(n_tanks=0), dict(n_tanks=-2), dict(n_tanks=2.5),
    dict(n_tanks=3, areas_m2=(50.0, 50.0)),
    dict(n_tanks=2, areas_m2=(50.0, 0.0)),
    dict(n_tanks=2, areas_m2=(50.0, -1.0)),
    dict(n_tanks=2, areas_m2=(50.0, math.nan)),
    dict(n_tanks=2, heights_m=(8.0,)),
    dict(n_tanks=2, heights_m=(8.0, 0.0)),
    dict(n_tanks=2, heights_m=(8.0, math.inf)),
    dict(q_min_kg_min=-1.0), dict(q_min_kg_min=9000.0), dict(q_min_kg_min=9500.0),
    dict(rho_kg_m3=0.0), dict(rho_kg_m3=-1000.0),
    pytest.param(dict(rho_kg_m3=math.nan)),
])
def test_line_params_refuse_bad_values(kwargs):
    with pytest.raises(ValueError):
        LineParams(**kwargs)


@pytest.mark.parametrize('levels', [
    [4.0, 4.0], [4.0, 4.0, 4.0, 4.0], [4.0, -0.1, 4.0], [4.0, 8.1, 4.0], [4.0, math.nan, 4.0],
])
def test_tank_line_refuses_bad_initial_levels(levels):
    with pytest.raises(ValueError):
        TankLine(LineParams(), levels)


@pytest.mark.parametrize('setpoints', [[4500.0] * 3, [4500.0] * 5, []])
def test_step_refuses_wrong_number_of_flows(setpoints):
    plant = TankLine(LineParams())
    with pytest.raises(ValueError):
        plant.step(setpoints, DT)
    assert plant.levels_m == [4.0] * 3 and plant.t_min == 0.0, 'refused step changed state'


@pytest.mark.parametrize('setpoints, dt', [
    pytest.param([4500.0] * 4, 0.0),
    pytest.param([4500.0] * 4, -1.0),
    pytest.param([4500.0] * 4, math.nan),
    pytest.param([math.nan, 4500.0, 4500.0, 4500.0], DT),
])
def test_step_refuses_bad_sample_time_or_setpoint(setpoints, dt):
    plant = TankLine(LineParams())
    with pytest.raises(ValueError):
        plant.step(setpoints, dt)


@pytest.mark.parametrize('index, value', [
    (-1, 3000.0), (4, 3000.0), (1, -1.0), (1, 9000.5), (1, math.nan), (1, math.inf),
])
def test_set_flow_maximum_refuses_bad_index_or_value(index, value):
    plant = TankLine(LineParams())
    with pytest.raises(ValueError):
        plant.set_flow_maximum(index, value)
    assert plant.flow_maxima_kg_min == [9000.0] * 4, 'refused maximum changed state'
