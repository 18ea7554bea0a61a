"""Limit cycles: Hagglund's oscillation detection in metrics.json, and the unmeasured
moving bottleneck that used to put src_tracking into one (issue 17).

Truth: synthetic level errors with a known answer (a sine well above the acceptable
amplitude, a SIMC step response with its single overshoot, white noise), and the same
scenario with every plug measured as the reference for the unmeasured run.
"""
import math

import numpy as np
from numpy.testing import assert_allclose
import pytest

from tank_plant.model import LineParams
from tank_plant.scenario import load_scenario
from tank_sim.closed_loop import simulate
from tank_sim.metrics import (compute_metrics, flow_reversals, load_disturbance_times,
                              max_in_window, OSCILLATION_IAE_LIMIT_M_MIN,
                              OSCILLATION_N_LIMIT, OSCILLATION_SUPERVISION_MIN,
                              swing_reversal_times)
from tank_sim.record import RunRecord

#: Its tests share a module-scoped fixture: one xdist worker builds it (conftest.py).
pytestmark = pytest.mark.xdist_group('test_core_limit_cycles')

PARAMS = LineParams()
DT = 10.0 / 60.0
DURATION_MIN = 300.0


def synthetic_record(errors_m, flows=None, n_tanks=1):
    """A RunRecord whose tank 1 has level error ``errors_m[k]`` (setpoint 4 m)."""
    record = RunRecord('synthetic', 'synthetic', n_tanks, DT)
    for k, e in enumerate(errors_m):
        q = [4500.0] * (n_tanks + 1) if flows is None else flows[k]
        record.append(k * DT, [4.0 + e] * n_tanks, q, [9000.0] * (n_tanks + 1), 4500.0,
                      [4.0] * n_tanks)
    record.final_levels = [4.0 + errors_m[-1]] * n_tanks
    return record


def times(n=int(DURATION_MIN / DT)):
    return np.arange(n) * DT


def test_parameters_follow_hagglunds_rule():
    """IAE_lim = 2 a / omega_u with a = 0.02 m, omega_u = 1/tau_c, tau_c = 3 min; T_sup =
    5 T_u; n_lim = 10."""
    assert_allclose(OSCILLATION_IAE_LIMIT_M_MIN, 2 * 0.02 * 3.0, rtol=1e-12, err_msg='IAE_lim')
    assert_allclose(OSCILLATION_SUPERVISION_MIN, 5 * 2 * math.pi * 3.0, rtol=1e-12,
                    err_msg='T_sup')
    assert OSCILLATION_N_LIMIT == 10


def test_a_sine_of_0p1_m_and_10_min_is_a_limit_cycle():
    """Half-period IAE 2 A T / (2 pi) = 0.318 m min > 0.12: two load disturbances per
    period, 18 or 19 in a 94.2-min window (one per crossing, to one crossing)."""
    e = 0.1 * np.sin(2 * math.pi * times() / 10.0 + 0.3)
    m = compute_metrics(synthetic_record(list(e)))
    assert m['limit_cycle']
    expected = 2 * OSCILLATION_SUPERVISION_MIN / 10.0
    assert_allclose(m['oscillation_load_disturbances'][0], expected, atol=1.0,
                    err_msg='load disturbances in the window')


def test_a_simc_step_response_is_not_a_limit_cycle():
    """One tank's level after a 2250 kg/min inflow step: dh = dq t e^(-t/6) / (rho A)
    (docs/structures.md section 2; peak 0.099 m, no zero crossing), and the same with one
    overshoot of 13.5 % as a second half-period: at most two load disturbances."""
    t = times()
    rho_a = 1000.0 * math.pi * 16.0
    dh = 2250.0 * t * np.exp(-t / 6.0) / rho_a
    with_overshoot = np.where(t < 12.0, dh, -0.135 * 0.099 * np.sin(math.pi * (t - 12) / 24)
                              * (t < 36.0))
    for e in (dh, with_overshoot):
        m = compute_metrics(synthetic_record(list(e)))
        assert not m['limit_cycle']
        assert m['oscillation_load_disturbances'][0] <= 2


def test_white_noise_of_0p01_m_is_not_a_limit_cycle():
    """sigma = 0.01 m, one sample (10 s) per value: a half-period's IAE is about
    sigma dt = 0.002 m min, far below 0.12."""
    e = np.random.default_rng(1).normal(0.0, 0.01, times().size)
    m = compute_metrics(synthetic_record(list(e)))
    assert not m['limit_cycle']
    assert m['oscillation_load_disturbances'][0] == 0


def _flows(q1):
    return [[4500.0, q] for q in q1]


def test_valves_cycling_with_the_levels_on_one_side_is_a_limit_cycle():
    """A flow swinging +-1000 kg/min with a 2-min period while the level error stays 0:
    every half-period is a swing of 2000 kg/min reversing the last, 94 per window."""
    q = 4500.0 + 1000.0 * np.sign(np.sin(2 * math.pi * times() / 2.0 + 0.1))
    m = compute_metrics(synthetic_record([0.0] * q.size, _flows(q)))
    assert m['limit_cycle'] and m['flow_swing_reversals'][1] > OSCILLATION_N_LIMIT
    assert_allclose(m['flow_swing_reversals'][1], 2 * OSCILLATION_SUPERVISION_MIN / 2.0,
                    atol=2.0, err_msg='reversals in the window')


def test_valves_moved_by_reading_noise_or_a_plug_are_not_a_limit_cycle():
    """The report's SIMC gain on a reading with 0.01 m of white noise, unfiltered: moves of
    about 237 kg/min (one standard deviation), every sample; and one plug step of 1000."""
    kc = 1000.0 * math.pi * 16.0 / 3.0
    noise = np.random.default_rng(4).normal(0.0, 0.01, times().size)
    chatter = 4500.0 + kc * noise
    step = np.where(times() < 10.0, 4500.0, 3500.0)
    for q in (chatter, step):
        m = compute_metrics(synthetic_record([0.0] * q.size, _flows(q)))
        assert not m['limit_cycle'], m['flow_swing_reversals']
    assert swing_reversal_times(list(step), list(times())) == []
    # Swings +1200, -1200, +1500: two reversals, each counted when its swing ends.
    assert swing_reversal_times([0.0, 600.0, 1200.0, 0.0, 1500.0], [0, 1, 2, 3, 4]) == [4, 4]


def test_helpers_count_crossings_windows_and_reversals():
    e = [0.1, 0.1, 0.0, -0.1, -0.1, 0.1, 0.1]
    # Half-periods: [0.1, 0.1, 0] (IAE 0.2 dt), [-0.1, -0.1] (0.2 dt); the exact zero
    # belongs to neither; the last half-period never ends.
    assert load_disturbance_times(e, range(7), 1.0, 0.15) == [3, 5]
    assert load_disturbance_times(e, range(7), 1.0, 0.25) == []
    assert max_in_window([0.0, 1.0, 2.0, 10.0, 10.5], 1.0) == 2
    assert max_in_window([], 5.0) == 0
    assert flow_reversals([0.0, 100.0, 0.0, 30.0, 130.0, 200.0, 100.0]) == 3
    assert flow_reversals([0.0, 40.0, 0.0, 40.0]) == 0, 'moves under 50 kg/min do not count'


def run(name, structure='src_tracking', unmeasured=False, n_tanks=3):
    params = LineParams(n_tanks=n_tanks)
    scenario = load_scenario(name, params)
    if unmeasured:
        scenario = scenario.with_options(unmeasured=True)
    return compute_metrics(simulate(params, structure, scenario, duration_min=DURATION_MIN))


@pytest.fixture(scope='module')
def moving_bottleneck():
    return run('moving_bottleneck'), run('moving_bottleneck', unmeasured=True)


def test_unmeasured_moving_bottleneck_is_no_limit_cycle(moving_bottleneck):
    """Issue 17, measured defect. Before the fix: TV 392,063 kg/min against 33,487 measured,
    max deviation 0.664 m; the flows chattered for 25 min (54 swing reversals in a window)
    with the level errors on one side of zero (Hagglund's measure: 2 load disturbances)."""
    measured, unmeasured = moving_bottleneck
    tv_m, tv_u = sum(measured['flow_total_variation']), sum(unmeasured['flow_total_variation'])
    assert tv_u <= 1.5 * tv_m, f'TV {tv_u:.0f} against {tv_m:.0f} measured'
    assert max(unmeasured['max_abs_level_dev_m']) <= 0.15, unmeasured['max_abs_level_dev_m']
    assert not unmeasured['limit_cycle'], unmeasured['flow_swing_reversals']
    assert max(unmeasured['flow_reversals']) <= 5, unmeasured['flow_reversals']
    assert not unmeasured['overflow_events'] and not unmeasured['dry_events']
    assert_allclose(unmeasured['final_flows_kg_min'], [4500.0] * 4, atol=1.0,
                    err_msg='back at the nominal throughput after the clearing')


@pytest.mark.parametrize('unmeasured', [False, True])
def test_level_noise_is_not_a_limit_cycle(unmeasured):
    """q3_plug_noise (sigma 0.01 m on the sensors): nothing detected for src_tracking."""
    m = run('q3_plug_noise', unmeasured=unmeasured)
    assert not m['limit_cycle'], m['oscillation_load_disturbances']
    assert max(m['oscillation_load_disturbances']) <= 2


def test_unmeasured_q3_plug_still_moves_the_tpm_one_sample_after_the_plug():
    m = run('q3_plug', unmeasured=True)
    assert_allclose(m['tpm_response_min'], DT, atol=1e-9, err_msg='TPM response [min]')
    assert not m['limit_cycle']


# --- a measured plug told one sample late --------------------------------------------------

def run_plug_told_late(n_tanks, pipe, lag_samples, duration_min=12.0, plug_min=2.0,
                       held=(), felt_part=1.0):
    """src_tracking on a measured plug (pipe ``pipe`` to 3500 kg/min at ``plug_min``) whose
    conditions reach the stations ``lag_samples`` after the plant's disturbance: what a
    station answers with when the supervisor misses its deadline at the plug's sample (rule
    4 of tank_src_controllers.protocol: the conditions in force, the newest received).
    At the samples in ``held`` every answer comes late: the plant holds the setpoints it
    took before (tank_plant.step_gate), as it does in real time.

    ``felt_part`` < 1: the plug acts only for that last part of its first sample, as on a
    PLC whose clock runs free (docs/plant_io.md): the flows the stations then read are the
    sample's means, between the old flow and the plug's."""
    from tank_plant.model import TankLine
    from tank_plant.scenario import Conditions, Event, FLOW_MAX
    from tank_src_controllers.protocol import SrcLine
    params = LineParams(n_tanks=n_tanks)
    plant = TankLine(params)
    line = SrcLine(params, DT * 60.0, 'src_tracking')
    nominal = Conditions.nominal(params, 'src_tracking')
    plugged = nominal.apply(Event(plug_min, FLOW_MAX, pipe, 3500.0))
    plug_k = int(round(plug_min / DT))
    applied = params.nominal_flows()
    taken = list(applied)
    flows = []
    for k in range(int(round(duration_min / DT))):
        told = plugged if k >= plug_k + lag_samples else nominal
        setpoints = line.step(k * DT * 60.0, plant.levels_m, told, applied)
        if k not in held:
            taken = list(setpoints)
        if k == plug_k and felt_part < 1.0:
            plant.set_disturbances(nominal.flow_maxima, (0.0,) * n_tanks)
            before = plant.step(taken, (1.0 - felt_part) * DT).applied_flows_kg_min
            plant.set_disturbances(plugged.flow_maxima, (0.0,) * n_tanks)
            after = plant.step(taken, felt_part * DT).applied_flows_kg_min
            applied = [(1.0 - felt_part) * b + felt_part * a for b, a in zip(before, after)]
        else:
            maxima = plugged.flow_maxima if k >= plug_k else nominal.flow_maxima
            plant.set_disturbances(maxima, (0.0,) * n_tanks)
            applied = list(plant.step(taken, DT).applied_flows_kg_min)
        flows.append(applied)
    return np.array(flows), plant.levels_m, plug_k


@pytest.mark.parametrize('n_tanks, pipe', [(3, 3), (3, 2), (5, 5), (5, 3)])
def test_a_plug_told_one_sample_late_is_answered_as_one_told_on_time(n_tanks, pipe):
    """A measured plug whose conditions come a sample after the plant felt it (seen in CI:
    the fault matrix's src_tank_3+plant row ended at [3675, 3675, 3500, 3500], exactly the
    unmeasured run) is still the known plug: the line is at the plug's capacity within a
    sample of the on-time answer, not after the tens of samples of feedback alone."""
    on_time, _, plug_k = run_plug_told_late(n_tanks, pipe, 0)
    late, levels, _ = run_plug_told_late(n_tanks, pipe, 1)
    # Upstream of the plug (q_0..q_pipe) the flows are the plug's; the level feedback alone
    # takes the flows downstream of it back to it. Told late, the plugged tank stored one
    # sample of the old throughput above the plug's, (4500 - 3500) dt, which the flows
    # give back below capacity: within the fault matrix's 100 kg/min of it, not at it.
    settled = plug_k + 4
    assert_allclose(on_time[settled:, :pipe + 1], 3500.0, atol=1.0,
                    err_msg='the on-time answer (the reference) is not at capacity')
    assert_allclose(late[settled:, :pipe + 1], 3500.0, atol=100.0,
                    err_msg=f'told one sample late, the line is not at capacity '
                            f'{settled - plug_k} samples after the plug: {late[-1]}')
    assert_allclose(late[settled:], on_time[settled:], atol=100.0,
                    err_msg='told one sample late, the flows downstream of the plug differ')
    assert_allclose(levels[:pipe], 4.0, atol=0.01,
                    err_msg='upstream of the plug, the stored sample is not given back')


@pytest.mark.parametrize('felt_part', [0.1, 0.5, 0.9])
@pytest.mark.parametrize('n_tanks, pipe', [(3, 3), (3, 2), (5, 5), (5, 3)])
def test_a_plug_felt_inside_a_sample_is_answered_as_one_told_on_time(
        n_tanks, pipe, felt_part):
    """A plug that acts inside a sample and is told at the next one: against a PLC, whose
    clock runs free, the flows read at the plug's sample are means over that sample, between
    the old flow and the plug's (seen in the fault matrix's PLC rows: a first TPM move of
    3445 to 4342 kg/min for a 3500 kg/min plug, then minutes of feedback alone; a row under
    load ended at q0 = 3392 kg/min, 16 min after the plug). The limit now known set that
    flow, not the controller's v: the line is at the plug's capacity within a sample of the
    on-time answer, as when it is told a whole sample late.

    Truth, from mass balance: the plugged tank stored at most one sample of the old
    throughput above the plug's, (4500 - 3500) dt, which the flows give back below capacity:
    within 100 kg/min of it four samples after the plug, as for a plug told a sample late.
    """
    on_time, _, plug_k = run_plug_told_late(n_tanks, pipe, 0)
    felt, levels, _ = run_plug_told_late(n_tanks, pipe, 1, felt_part=felt_part)
    settled = plug_k + 4
    assert_allclose(felt[settled:, :pipe + 1], 3500.0, atol=100.0,
                    err_msg=f'felt for {felt_part:g} of a sample before it was told, the '
                            f'line is not at capacity {settled - plug_k} samples after the '
                            f'plug: {felt[settled]}')
    assert_allclose(felt[settled:], on_time[settled:], atol=100.0,
                    err_msg='felt inside a sample, the flows downstream of the plug differ')
    assert_allclose(levels[:pipe], 4.0, atol=0.01,
                    err_msg='upstream of the plug, the stored part of a sample is not given back')


# --- answers the plant held --------------------------------------------------------------

@pytest.mark.parametrize('n_tanks, pipe', [(3, 3), (3, 2), (5, 5), (5, 3)])
def test_answers_the_plant_held_neither_lock_the_tpm_nor_make_it_cycle(n_tanks, pipe):
    """CI's partition run (x60, under load) ended with the q3 plug in force at flows
    [4500, 4441, 3005, 2101]: the TPM back at its old flow. Its answers had come late for
    runs of up to 4 samples, and the plant held the setpoints it took before. src_tracking
    read a held outlet below its last setpoint as a plug it was not told of, and tracked
    held flows as its own: the MVs wound against each other.

    Here every answer comes late at the plug's sample and the 2 after it, and for 4 samples
    twice later. Truth, from physics: the plug's capacity is the line's throughput, so at
    the end every flow upstream of it is at 3500 kg/min and the levels at their setpoints
    (the volume stored while the plant held the old flows given back); a moving TPM makes
    no reversal of its moves above the limit-cycle measure's threshold. Before the fix all
    four cases failed: the 3-tank q3 case ended at q0 = 2971 kg/min, the 5-tank q5 case at
    q0 = 1790 kg/min, 25 min after the plug.
    """
    plug_k = 12
    held = {plug_k, plug_k + 1, plug_k + 2} | set(range(plug_k + 12, plug_k + 16)) \
        | set(range(plug_k + 27, plug_k + 31))
    flows, levels, _ = run_plug_told_late(n_tanks, pipe, 0, duration_min=25.0,
                                          plug_min=plug_k * DT, held=held)
    on_time, on_time_levels, _ = run_plug_told_late(n_tanks, pipe, 0, duration_min=25.0,
                                                    plug_min=plug_k * DT)
    assert_allclose(flows[-1, :pipe + 1], 3500.0, atol=5.0,
                    err_msg=f'not at the plug\'s capacity at the end: {flows[-1]}')
    assert_allclose(levels[:pipe], 4.0, atol=0.01,
                    err_msg='upstream of the plug the levels are not back at setpoint')
    # Downstream of it the level feedback alone brings the flows down to the plug's, as
    # when nothing was held (the reference run: the same plug, every answer on time).
    assert_allclose(levels[pipe:], on_time_levels[pipe:], atol=0.002,
                    err_msg='downstream of the plug the levels differ from the on-time run')
    assert_allclose(flows[-1, pipe + 1:], on_time[-1, pipe + 1:], atol=5.0,
                    err_msg='downstream of the plug the flows differ from the on-time run')
    reversals = flow_reversals(list(flows[plug_k:, 0]))
    assert reversals == 0, f'the TPM reversed its moves {reversals} times: {flows[:, 0]}'
    assert flows[:, :pipe + 1].min() >= 3000.0, \
        f'a flow upstream of the plug fell {3500 - flows[:, :pipe + 1].min():.0f} kg/min ' \
        f'below its capacity'
