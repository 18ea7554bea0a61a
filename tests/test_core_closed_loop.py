"""Closed loop (tank_sim.closed_loop.simulate) against physics and the report's results.

Sources of truth:

* steady state: at rest every level is at its setpoint and every flow equals the line's
  capacity, the smallest of the flow maxima and the TPM setpoint (mass balance of a line at
  rest; docs/design.md "moving the TPM to wherever the bottleneck is"); the capacities below are
  read from the scenario descriptions, not from the code;
* pi_outlet under a downstream plug: the report's figure 7 structure cannot move the TPM, so
  the plugged tank fills at (q_in - q_plug)/(rho A) until it overflows (eq. 23);
* report chapter 4: SRC moves the TPM only after a long windup delay on the q3 plug (figure
  14), much shorter on the q1 plug (figure 13); the bias update shortens it (figures 15, 16);
* docs/design.md §2 item 5: the windup-free SRC (src_tracking) moves the TPM within samples;
* mass balance of the whole line, eq. 22;
* metrics: definitions in tank_sim/metrics.py, checked by hand on small synthetic records.
"""
import functools
import math

from numpy.testing import assert_allclose
import pytest

from tank_plant.model import LineParams, TankLine
from tank_plant.scenario import Conditions, load_scenario
from tank_sim.closed_loop import LineControl, simulate
from tank_sim.metrics import compute_metrics, tpm_response_min
from tank_sim.record import RunRecord

RHO = 1000.0
CAP = RHO * math.pi * 4.0 ** 2                 # rho A [kg/m], 8 m diameter tanks
DT = 10.0 / 60.0                               # 10 s samples [min]
H_SP = 4.0
SRC_FAMILY = ('src', 'src_bias', 'src_tracking')
#: Line capacity at the end of each scenario [kg/min], from the scenario descriptions:
#: min(flow maxima, TPM setpoint) with all pipes 9000 and the TPM setpoint 4500 unless changed.
CAPACITY = {
    'q1_plug': 2250.0,             # q1 plugged to 2250
    'q3_plug': 3500.0,             # q3 plugged to 3500
    'plug_cleared': 4500.0,        # q3 plug removed: TPM setpoint limits again
    'moving_bottleneck': 4500.0,   # both plugs removed at 200 min
    'throughput_up': 6000.0,       # TPM setpoint raised to 6000
    'two_plugs': 3500.0,           # q1 to 4000 and q3 to 3500: q3 is the bottleneck
}
SCENARIOS = sorted(CAPACITY)
PLUG_TIME_MIN = 10.0               # every shipped scenario starts at 10 min


@functools.lru_cache(maxsize=None)
def run(structure, scenario, n=3, duration=300.0):
    params = LineParams(n_tanks=n)
    return simulate(params, structure, load_scenario(scenario, params), duration)


def settle_duration(scenario, n):
    """300 min; for N = 5 at least 200 min after the last event.

    A change passes through N PI level loops in series; each passes an inflow step on with
    the flow response (1 + 12 s)/(1 + 6 s)^2 (SIMC, tau_c = 3, tau_I = 12), so the tail of
    the cascade grows with N. With N = 5, 100 min after moving_bottleneck's last event (200
    min) the outlet is still 2.7 kg/min from capacity (decaying, 0.02 kg/min by 330 min).
    """
    if n <= 3:
        return 300.0
    last = max(e.t_min for e in load_scenario(scenario, LineParams(n_tanks=n)).events)
    return max(300.0, last + 200.0)


def tpm_move_min(record, t_event=PLUG_TIME_MIN, threshold=1.0):
    """Minutes from t_event until q0 differs from its value before t_event by > threshold."""
    before = [q[0] for t, q in zip(record.t_min, record.flows) if t < t_event - 1e-9][-1]
    for t, q in zip(record.t_min, record.flows):
        if t >= t_event - 1e-9 and abs(q[0] - before) > threshold:
            return t - t_event
    return math.inf


def max_level_dev(record):
    n = record.n_tanks
    rows = record.levels + [record.final_levels]
    return [max(abs(h[i] - H_SP) for h in rows) for i in range(n)]


def events_of(record, kind):
    return [(e['tank'], e['t_min']) for e in record.events if e['kind'] == kind]


# ----------------------------------------------------------------------------------------
# Steady state at the bottleneck's capacity
# ----------------------------------------------------------------------------------------

@pytest.mark.parametrize('n, structure', [(3, s) for s in SRC_FAMILY]
                         + [(5, 'src_bias'), (5, 'src_tracking')])
@pytest.mark.parametrize('scenario', SCENARIOS)
def test_src_structures_end_at_setpoint_and_capacity(scenario, structure, n):
    record = run(structure, scenario, n, settle_duration(scenario, n))
    assert_allclose(record.final_levels, [H_SP] * n, rtol=0, atol=0.01,
                    err_msg=f'{structure} on {scenario} (N={n}): levels not at setpoint')
    assert_allclose(record.flows[-1], [CAPACITY[scenario]] * (n + 1), rtol=0, atol=1.0,
                    err_msg=f'{structure} on {scenario} (N={n}): flows not at the capacity')
    assert events_of(record, 'overflow') == [] and events_of(record, 'dry') == []


# ----------------------------------------------------------------------------------------
# pi_outlet: the baseline cannot move the TPM and overflows
# ----------------------------------------------------------------------------------------

@pytest.mark.parametrize('scenario, tank, surplus', [
    ('q3_plug', 3, 4500.0 - 3500.0),        # tank 3 fills at 1000 kg/min
    ('q1_plug', 1, 4500.0 - 2250.0),        # tank 1 fills at 2250 kg/min
])
def test_pi_outlet_overflows_the_plugged_tank_at_the_analytic_time(scenario, tank, surplus):
    record = run('pi_outlet', scenario)
    t_full = PLUG_TIME_MIN + (8.0 - 4.0) * CAP / surplus      # 4 m of room at `surplus`
    overflows = events_of(record, 'overflow')
    assert [t for t, _ in overflows] == [tank], f'expected one overflow of tank {tank}'
    assert_allclose(overflows[0][1], t_full, rtol=0, atol=DT,
                    err_msg='overflow not at the analytic time (within one sample)')
    assert_allclose([q[0] for q in record.flows], 4500.0, rtol=0, atol=1e-9,
                    err_msg='pi_outlet must keep the TPM at 4500')
    assert_allclose(record.final_levels[tank - 1], 8.0, rtol=0, atol=1e-9,
                    err_msg='the plugged tank ends full')


# ----------------------------------------------------------------------------------------
# The report's windup delays (chapter 4)
# ----------------------------------------------------------------------------------------

def test_src_moves_the_tpm_only_after_tens_of_minutes_on_q3_plug():
    """Figure 14: v must unwind through MV1's unused range before MV2 (the inlet) moves."""
    assert tpm_move_min(run('src', 'q3_plug')) > 20.0


def test_bias_update_shortens_the_delay():
    """Figures 15-16: the bias update removes part of the delay, on both plugs."""
    for scenario in ('q3_plug', 'q1_plug'):
        src, bias = tpm_move_min(run('src', scenario)), tpm_move_min(run('src_bias', scenario))
        assert bias < src, f'{scenario}: src_bias ({bias} min) not faster than src ({src} min)'


@pytest.mark.parametrize('structure', ['src', 'src_bias'])
def test_inlet_plug_delay_much_shorter_than_outlet_plug_delay(structure):
    """Chapter 4: the q1 plug needs only tank 1 to unwind, the q3 plug three tanks."""
    q1, q3 = (tpm_move_min(run(structure, s)) for s in ('q1_plug', 'q3_plug'))
    assert q1 < 0.5 * q3, f'{structure}: q1 delay {q1} min not much shorter than q3 {q3} min'


@pytest.mark.parametrize('structure, v_to_travel', [
    # src: v goes from 0 (MV1 = 4500) through the split (4500, MV1 = 9000) and then MV2 must
    # fall from 9000 to the TPM setpoint 4500 before q0 moves: 9000 in v.
    ('src', 9000.0),
    # src_bias: MV2's maximum is the TPM setpoint, so q0 moves once v passes the split: 4500.
    ('src_bias', 4500.0),
])
def test_q1_plug_delay_is_the_analytic_unwinding_time(structure, v_to_travel):
    """Until q0 moves, tank 1 rises at 2250/(rho A) m/min; with K_c = -rho A/3, tau_I = 12
    (SIMC) the PI output is v(t) = (rho A/3)(dh + int dh/12) = 750 (t + t^2/24) kg/min.
    The TPM moves when v has travelled v_to_travel: t^2 + 24 t - 24 v_to_travel/750 = 0."""
    t_analytic = -12.0 + math.sqrt(144.0 + 24.0 * v_to_travel / 750.0)   # 8.79 / 4.97 min
    assert_allclose(tpm_move_min(run(structure, 'q1_plug')), t_analytic, rtol=0, atol=2 * DT,
                    err_msg=f'{structure}: TPM delay on q1_plug is not the unwinding time')


@pytest.mark.parametrize('structure', ('pi_outlet',) + SRC_FAMILY)
@pytest.mark.parametrize('scenario, tank, step', [
    ('q1_plug', 2, -2250.0),          # tank 2's inflow q1 drops 4500 -> 2250 at once
    ('throughput_up', 1, 1500.0),     # tank 1's inflow q0 rises 4500 -> 6000 at once
])
def test_level_peak_after_an_inflow_step_is_the_simc_one(structure, scenario, tank, step):
    """With the outlet on SIMC PI control (tau_c = 3, tau_I = 12) an inflow step dq gives
    h(s)/q_in(s) = 36 s / (rho A (1 + 6 s)^2), i.e. dh(t) = dq t e^{-t/6} / (rho A): the peak
    is 6 dq / (e rho A) at t = 6 min (continuous time; 10 s sampling: 1 %, one sample)."""
    record = run(structure, scenario)
    dev = [h[tank - 1] - H_SP for h in record.levels]
    k_peak = max(range(len(dev)), key=lambda k: abs(dev[k]))
    assert_allclose(dev[k_peak], 6.0 * step / (math.e * CAP), rtol=0.01,
                    err_msg=f'{structure} on {scenario}: peak level deviation of tank {tank}')
    assert_allclose(record.t_min[k_peak] - PLUG_TIME_MIN, 6.0, rtol=0, atol=DT + 1e-9,
                    err_msg='time of the peak (within one sample)')


@pytest.mark.parametrize('n', [3, 5])
@pytest.mark.parametrize('scenario', SCENARIOS)
def test_src_tracking_moves_the_tpm_at_once_without_larger_deviations(scenario, n):
    tracking = run('src_tracking', scenario, n, settle_duration(scenario, n))
    bias = run('src_bias', scenario, n, settle_duration(scenario, n))
    assert tpm_move_min(tracking) <= 2.0, f'src_tracking on {scenario}: TPM moved late'
    # Tanks upstream of the bottleneck see no deviation with tracking; tanks downstream see
    # the same inflow change in both structures, hence equal deviations (1e-6 m tolerance).
    dev_tracking, dev_bias = max_level_dev(tracking), max_level_dev(bias)
    for i, (a, b) in enumerate(zip(dev_tracking, dev_bias), start=1):
        assert a <= b + 1e-6, (f'{scenario} N={n} tank {i}: src_tracking deviation {a:.4f} m '
                               f'larger than src_bias {b:.4f} m')
    assert tracking.events == [], f'src_tracking on {scenario}: plant events {tracking.events}'


def test_src_tracking_beats_src_bias_on_the_report_case():
    """q3 plug: the TPM moves within 2 min and tanks 1-3 deviate far less than with bias."""
    tracking, bias = run('src_tracking', 'q3_plug'), run('src_bias', 'q3_plug')
    assert tpm_move_min(tracking) <= 2.0 < tpm_move_min(bias)
    assert max(max_level_dev(tracking)) < 0.5 * max(max_level_dev(bias))


def run_unknown_plug(structure, duration=300.0):
    """q3 plugged to 3500 at 10 min in the plant only: the controllers are not told."""
    params = LineParams()
    plant, conditions = TankLine(params), Conditions.nominal(params, structure)
    applied = params.nominal_flows()
    control = LineControl(params, DT)
    record = RunRecord(structure, 'unknown_q3_plug', 3, DT)
    for k in range(round(duration / DT)):
        t = k * DT
        if k == round(PLUG_TIME_MIN / DT):
            plant.set_flow_maximum(3, 3500.0)
        levels = plant.levels_m
        setpoints, _mpc = control.step(t * 60.0, levels, conditions, applied)
        result = plant.step(setpoints, DT)
        applied = result.applied_flows_kg_min
        record.append(t, levels, applied, [9000.0] * 4, 4500.0, [H_SP] * 3)
        record.events += [{'t_min': e.t_min, 'tank': e.tank, 'kind': e.kind}
                          for e in result.events]
    record.final_levels = list(plant.levels_m)
    return record


@pytest.mark.parametrize('structure', ['src', 'src_bias', 'src_tracking'])
def test_unknown_plug_is_still_handled(structure):
    """The report's SRC needs no knowledge of the plug: the level rises, v winds through the
    split and the inlet takes over. A structure that overflows here depends on being told."""
    record = run_unknown_plug(structure)
    assert events_of(record, 'overflow') == [], f'{structure}: overflow with an unknown plug'
    assert tpm_move_min(record) < 60.0
    assert_allclose(record.final_levels, [H_SP] * 3, rtol=0, atol=0.01,
                    err_msg=f'{structure}: levels not back at setpoint')


# ----------------------------------------------------------------------------------------
# Mass balance of the whole loop
# ----------------------------------------------------------------------------------------

#: Overflow of pi_outlet [kg], by hand: the plugged tank is full 4 m after the plug and then
#: spills the surplus until the end (300 min) or until the plug is cleared.
PI_OUTLET_OVERFLOW = {
    'q3_plug': {3: 1000.0 * (300.0 - PLUG_TIME_MIN) - 4.0 * CAP},
    'q1_plug': {1: 2250.0 * (300.0 - PLUG_TIME_MIN) - 4.0 * CAP},
    'moving_bottleneck': {1: 2250.0 * (200.0 - 100.0) - 4.0 * CAP},  # q1 plug 100..200 min
}


@pytest.mark.parametrize('structure', ('pi_outlet',) + SRC_FAMILY)
@pytest.mark.parametrize('scenario', SCENARIOS)
def test_closed_loop_mass_balance(structure, scenario):
    """sum(q0) dt - sum(qN) dt - overflow = change of inventory, to 1e-6 relative."""
    record = run(structure, scenario)
    n = record.n_tanks
    expected_overflow = (PI_OUTLET_OVERFLOW.get(scenario, {}) if structure == 'pi_outlet'
                         else {})
    inflow = sum(q[0] for q in record.flows) * DT
    outflow = sum(q[n] for q in record.flows) * DT
    inventory = sum(CAP * (record.final_levels[i] - record.levels[0][i]) for i in range(n))
    assert_allclose(inflow - outflow - sum(expected_overflow.values()), inventory,
                    rtol=0, atol=1e-6 * inflow,
                    err_msg=f'{structure} on {scenario}: line mass balance violated')
    # The same per tank: what a tank received and did not pass on or keep is its overflow.
    for i in range(n):
        net = sum(q[i] - q[i + 1] for q in record.flows) * DT
        stored = CAP * (record.final_levels[i] - record.levels[0][i])
        assert_allclose(net - stored, expected_overflow.get(i + 1, 0.0), rtol=0,
                        atol=1e-6 * inflow,
                        err_msg=f'{structure} on {scenario}: tank {i + 1} balance')
    # ...and sample by sample where no tank is at a limit: h_{k+1} = h_k + B q_k dt (eq. 23).
    levels = record.levels + [record.final_levels]
    for k, q in enumerate(record.flows):
        if all(0.0 < h < 8.0 for h in levels[k] + levels[k + 1]):
            step = [levels[k][i] + (q[i] - q[i + 1]) * DT / CAP for i in range(n)]
            assert_allclose(levels[k + 1], step, rtol=1e-12, atol=1e-12,
                            err_msg=f'{structure} on {scenario}: sample {k} not eq. 23')


# ----------------------------------------------------------------------------------------
# Metrics on synthetic records (hand computations)
# ----------------------------------------------------------------------------------------

def synthetic(n=1, dt=0.5):
    """Five samples of one tank, plug at t = 1.0; every number below is chosen by hand.

    The disturbance (the first change of the conditions in force) is the q1 plug that shows in
    the row of t = 1.0.
    """
    record = RunRecord('src', 'synthetic', n, dt)
    rows = [  # t, h1, (q0, q1), (q0_max, q1_max), tpm_sp, h1_sp
        (0.0, 4.0, (4500.0, 4500.0), (9000.0, 9000.0), 4500.0, 4.0),
        (0.5, 4.2, (4500.0, 4500.0), (9000.0, 9000.0), 4500.0, 4.0),
        (1.0, 3.9, (4500.0, 3000.0), (9000.0, 3500.0), 4500.0, 4.0),
        (1.5, 4.0, (4499.5, 3400.0), (9000.0, 3500.0), 4500.0, 4.0),
        (2.0, 4.1, (3800.0, 3600.0), (9000.0, 3500.0), 4000.0, 4.1),
    ]
    for t, h, q, qmax, tpm, hsp in rows:
        record.append(t, [h], list(q), list(qmax), tpm, [hsp])
    record.final_levels = [3.7]
    return record


def test_metrics_by_hand():
    m = compute_metrics(synthetic())
    # |h - h_sp| = 0, 0.2, 0.1, 0, 0 (the last sample's setpoint is 4.1); final 3.7 vs 4.1.
    assert_allclose(m['iae_level_m_min'], [(0.2 + 0.1) * 0.5], rtol=1e-12, err_msg='IAE')
    assert_allclose(m['max_abs_level_dev_m'], [0.4], rtol=1e-12,
                    err_msg='max |h - h_sp| (final level included)')
    # TPM: before the plug q0 = 4500; |4499.5 - 4500| <= 1 does not count; 3800 at t = 2.0.
    assert_allclose(m['tpm_response_min'], 1.0, rtol=1e-12, err_msg='TPM response')
    # capacity c_k = min(maxima, tpm): 4500, 4500, 3500, 3500, 3500 (4000 tpm, 3500 plug);
    # loss = sum max(0, c - q1) dt = (0 + 0 + 500 + 100 + 0) * 0.5
    assert_allclose(m['throughput_loss_kg'], 300.0, rtol=1e-12, err_msg='throughput loss')
    # total variation: q0 0+0+0.5+699.5, q1 0+1500+400+200
    assert_allclose(m['flow_total_variation'], [700.0, 2100.0], rtol=1e-12,
                    err_msg='flow total variation')
    assert m['final_levels_m'] == [3.7] and m['final_flows_kg_min'] == [3800.0, 3600.0]
    assert m['overflow_events'] == [] and m['dry_events'] == []
    assert_allclose(m['duration_min'], 2.5, rtol=1e-12, err_msg='duration')


def test_metrics_events_split_by_kind():
    record = synthetic()
    record.events = [{'t_min': 1.0, 'tank': 1, 'kind': 'overflow'},
                     {'t_min': 2.0, 'tank': 1, 'kind': 'dry'},
                     {'t_min': 2.5, 'tank': 1, 'kind': 'overflow'}]
    m = compute_metrics(record)
    assert [e['t_min'] for e in m['overflow_events']] == [1.0, 2.5]
    assert [e['t_min'] for e in m['dry_events']] == [2.0]


@pytest.mark.parametrize('q0, plug_sample, expected', [
    ([4500.0] * 5, 2, None),                                       # never moves
    ([4500.0, 4500.0, 4500.0, 4501.0, 4501.0], 2, None),           # exactly 1: not > 1
    ([4500.0, 4500.0, 4000.0, 4000.0, 4000.0], 2, 0.0),            # at the plug's sample
    ([4500.0, 4500.0, 4500.0, 4500.0, 4600.0], 1, 1.5),            # plug at 0.5, move at 2.0
    ([4500.0, 4500.0, 4500.0, 4000.0, 4000.0], None, None),        # no disturbance
    ([4500.0, 4000.0, 4000.0, 4000.0, 4000.0], 2, None),           # moved before, not after
])
def test_tpm_response_by_hand(q0, plug_sample, expected):
    """Samples every 0.5 min; the q1 maximum drops to 3500 at ``plug_sample``."""
    record = RunRecord('s', 'x', 1, 0.5)
    for k, q in enumerate(q0):
        q1_max = 3500.0 if plug_sample is not None and k >= plug_sample else 9000.0
        record.append(0.5 * k, [4.0], [q, 3500.0], [9000.0, q1_max], 4500.0, [4.0])
    result = tpm_response_min(record)
    if expected is None:
        assert result is None, f'expected no TPM move, got {result}'
    else:
        assert_allclose(result, expected, rtol=0, atol=1e-12, err_msg='TPM response')


def test_metrics_per_tank_for_two_tanks():
    record = RunRecord('s', 'x', 2, 1.0)
    record.append(0.0, [4.0, 3.0], [10.0, 10.0, 10.0], [9000.0] * 3, 4500.0, [4.0, 4.0])
    record.append(1.0, [4.5, 4.0], [10.0, 20.0, 5.0], [9000.0] * 3, 4500.0, [4.0, 4.0])
    record.final_levels = [4.0, 4.25]
    m = compute_metrics(record)
    assert_allclose(m['iae_level_m_min'], [0.5, 1.0], rtol=1e-12, err_msg='IAE per tank')
    assert_allclose(m['max_abs_level_dev_m'], [0.5, 1.0], rtol=1e-12, err_msg='max dev')
    assert_allclose(m['throughput_loss_kg'], (4500.0 - 10.0) + (4500.0 - 5.0), rtol=1e-12,
                    err_msg='loss against the TPM setpoint')
    assert_allclose(m['flow_total_variation'], [0.0, 10.0, 5.0], rtol=1e-12,
                    err_msg='total variation per flow')
