"""Real sensors: noise handling, failed transmitters, and what the controllers make of them.

Truth: the Kalman filter's own algebra (the steady-state variance it passes on white noise, a
discrete Lyapunov equation, checked by Monte Carlo; the same gain as the MPC's independent
numpy filter), physics (a level moves at most q_max dt / (rho A) = 0.0298 m per sample), the
fault-free run of the same structure, and the MPC's flow movement in the same scenario.
"""
import math

import numpy as np
from numpy.testing import assert_allclose
import pytest

from tank_msgs_py import codec, command_codec, contract
from tank_plant.level_observer import TankObserver
from tank_plant.model import LineParams
from tank_plant.scenario import load_scenario, parse_scenario, ScenarioError
from tank_plant.sensors import SensorFault, Transmitters
from tank_sim.closed_loop import simulate
from tank_sim.metrics import compute_metrics

#: Its tests share a module-scoped fixture: one xdist worker builds it (conftest.py).
pytestmark = pytest.mark.xdist_group('test_core_sensors')

PARAMS = LineParams()
LIMITS = codec.LineLimits.of(PARAMS)
DT_MIN = 10.0 / 60.0
RHO_A = 1000.0 * math.pi * 16.0
G = DT_MIN / RHO_A


# --- the levels message: one bad reading is not a bad message ------------------------

def test_one_failed_transmitter_leaves_the_other_readings():
    """Measured defect: unpack_levels refused the whole message for one NaN reading, so one
    bad sensor took every station's level away. Now it is that tank's reading only."""
    data = codec.pack_readings(60.0, [4.0, math.nan, 4.1])
    assert data[4:] == [contract.READING_GOOD, contract.READING_BAD, contract.READING_GOOD]
    t_s, levels = codec.unpack_levels(data, LIMITS)
    assert t_s == 60.0 and levels[0] == 4.0 and levels[2] == 4.1 and math.isnan(levels[1])
    # A reading outside the sensor's range, or marked bad, is lost the same way.
    for readings, qualities in (([4.0, 9.5, 4.0], [0, 0, 0]), ([4.0, 4.0, 4.0], [0, 2, 0])):
        _t, levels = codec.unpack_levels(codec.pack_readings(0.0, readings, qualities), LIMITS)
        assert [math.isnan(h) for h in levels] == [False, True, False], readings
    # `ros2 topic pub` by hand: [t_s, h1..hN], NaN for a lost reading.
    _t, levels = codec.unpack_levels([10.0, 4.0, float('nan'), 4.0], LIMITS)
    assert math.isnan(levels[1]) and levels[0] == 4.0


@pytest.mark.parametrize('data, words', [
    ([float('nan'), 4.0, 4.0, 4.0], 'not a finite number'),
    ([-10.0, 4.0, 4.0, 4.0], 'negative sample stamp'),
    ([0.0, 4.0, 4.0], 'expected 7 values'),
    ([0.0, 4.0, 4.0, 4.0, 0, 3, 0], 'reading quality 3 outside'),
    ([0.0, 4.0, 4.0, 4.0, 0, float('nan'), 0], 'reading quality nan'),
])
def test_a_bad_levels_message_is_refused(data, words):
    with pytest.raises(codec.InvalidMessage, match=words):
        codec.unpack_levels(data, LIMITS)


# --- the transmitters (plant side) ----------------------------------------------------

def test_transmitter_modes_read_as_specified():
    tx = Transmitters([8.0, 8.0, 8.0])
    levels = [4.0, 4.5, 5.0]
    assert tx.read(levels, 0) == levels
    tx.set_faults([SensorFault('lost'), SensorFault('frozen'), SensorFault('spike', 0.5)])
    moved = [4.1, 4.6, 5.1]
    first = tx.read(moved, 1)
    assert math.isnan(first[0]) and first[1] == 4.5 and first[2] == pytest.approx(5.6)
    assert tx.read(moved, 1)[1:] == first[1:], 'reading a sample again gives the same values'
    later = tx.read([4.2, 4.7, 5.2], 2)
    assert later[1] == 4.5, 'frozen holds the reading before its fault'
    assert later[2] == 5.2, 'a spike is one sample'
    tx.set_faults([SensorFault('stuck', 0.0), SensorFault('stuck', 20.0), SensorFault()])
    assert tx.read(levels, 3) == [0.0, 8.0, 5.0], 'stuck reads its value (in range)'
    saved = tx.state()
    other = Transmitters([8.0, 8.0, 8.0])
    other.restore(saved)
    assert other.read(levels, 4) == tx.read(levels, 4)


@pytest.mark.parametrize('entry, words', [
    ({'mode': 'melted'}, 'needs a mode'),
    ({'mode': 'stuck'}, 'value must be a finite number'),
    ({'mode': 'lost', 'value': 1.0}, 'takes no value'),
    ({'mode': 'stuck', 'value': 9.0}, 'stuck reading 9.0 m of tank 2 outside'),
    ({'mode': 'ok', 'target': 4}, 'tank 4 outside'),
    ({'mode': 'ok', 'measured': True}, 'never measured'),
])
def test_bad_sensor_events_are_refused(entry, words):
    event = dict({'t_min': 1, 'kind': 'sensor', 'target': 2}, **entry)
    with pytest.raises(ScenarioError, match=words):
        parse_scenario({'events': [event]}, PARAMS)


@pytest.mark.parametrize('text, expected', [
    ('2 stuck 0', (2, 'stuck', 0.0)), ('1 lost', (1, 'lost', 0.0)),
    ('3 spike -0.4', (3, 'spike', -0.4)), ('2 ok', (2, 'ok', 0.0)),
])
def test_sensor_command_parses(text, expected):
    assert command_codec.parse_cmd_sensor(text, LIMITS) == expected


@pytest.mark.parametrize('text', ['', '2', '4 lost', '2 melted', '2 stuck', '2 lost 1',
                                  'x stuck 1', '2 stuck nan', '2 stuck 9'])
def test_bad_sensor_commands_are_refused(text):
    with pytest.raises(codec.InvalidMessage):
        command_codec.parse_cmd_sensor(text, LIMITS)


# --- the estimate: the rule and its analytic check ------------------------------------

def _observer(**kw):
    return TankObserver(math.pi * 16.0, 1000.0, 8.0, DT_MIN, 9000.0, **kw)


def test_the_filter_passes_the_variance_its_algebra_says_on_white_noise():
    """Readings h = 4 m + v, v ~ N(0, 0.01^2), constant flows: the estimate's variance is
    sigma^2 sum(k^2) of the filter's impulse response, i.e. X[0, 0] of the Lyapunov equation
    X = A X A' + K sigma^2 K' with A = (I - K C) F (steady-state gain K)."""
    sigma = 0.01
    obs = _observer(noise_m=sigma)
    rng = np.random.default_rng(7)
    estimates = []
    for k in range(40000):
        estimates.append(obs.update(4.0 + sigma * rng.standard_normal(), 4500.0, 4500.0,
                                    4.0).level_m)
    # Steady-state gain from the filter's own covariance (converged long before the end).
    p11, p12, p22 = obs.p
    a = p11 - 2 * G * p12 + G * G * p22
    b = p12 - G * p22
    s = a + sigma ** 2
    gain = np.array([[a / s], [b / s]])
    f = np.array([[1.0, -G], [0.0, 1.0]])
    closed = (np.eye(2) - gain @ np.array([[1.0, 0.0]])) @ f
    x = np.zeros((2, 2))
    for _ in range(20000):
        x = closed @ x @ closed.T + gain @ gain.T * sigma ** 2
    analytic = x[0, 0]
    measured = np.var(estimates[5000:])
    assert_allclose(measured, analytic, rtol=0.1,
                    err_msg='estimate variance on white noise is not the filter\'s own')
    assert analytic < 0.02 * sigma ** 2, 'the filter should remove most of the noise'
    # Small-lambda limit of this model's steady-state Riccati equation, lambda = sigma_d G /
    # sigma_v (the level's random-walk rate against the noise): K_h = sqrt(2 lambda).
    lam = obs.disturbance_noise_kg_min * G / sigma
    assert_allclose(gain[0, 0], math.sqrt(2.0 * lam), rtol=0.02,
                    err_msg='level gain of the defaults is not the analytic sqrt(2 lambda)')


def test_the_station_filter_has_the_mpc_filters_gain():
    """Cross-check against the MPC's independent (numpy, Joseph form) Kalman filter on one
    tank with the same noise model: the same covariance after the same updates."""
    pytest.importorskip('casadi')
    from tank_mpc.estimator import DisturbanceKalmanFilter
    params = LineParams(n_tanks=1)
    mpc_kf = DisturbanceKalmanFilter(params, DT_MIN, 0.01, 0.0, 0.2, 10.0)
    obs = _observer()
    rng = np.random.default_rng(3)
    for _ in range(500):
        y = 4.0 + 0.01 * rng.standard_normal()
        mpc_kf.update(np.array([y]), np.array([4500.0, 4400.0]))
        obs.update(y, 4500.0, 4400.0, 4.0)
    assert_allclose([obs.h, obs.d], mpc_kf.z, rtol=1e-9, atol=1e-12,
                    err_msg='station estimate differs from the MPC estimator\'s')
    assert_allclose([obs.p[0], obs.p[1], obs.p[2]],
                    [mpc_kf.p[0, 0], mpc_kf.p[0, 1], mpc_kf.p[1, 1]], rtol=1e-6)


def test_the_estimate_is_the_reading_when_the_model_matches():
    obs = _observer()
    h = 4.0
    for k in range(50):
        # The flows delivered over the last sample, and the level they brought the tank to.
        inflow, outflow = 4500.0 + 100.0 * (k % 3), 4500.0
        if k:
            h += (inflow - outflow) * G
        out = obs.update(h, inflow, outflow, 4.0)
        assert out.level_m == pytest.approx(h, abs=1e-12) and out.trusted
        assert out.disturbance_kg_min == pytest.approx(0.0, abs=1e-9)


# --- the verdict: detected within the samples the issue asks ---------------------------

def _modes_on(scenario, structure='src_tracking', duration=120, n=3):
    """{sample k: [mode of each tank's reading as its station judged it at k]}."""
    modes = {}

    def record(k, control):
        seen = [s.observation for s in control.src.stations]
        if all(o is not None for o in seen):
            modes[k - 1] = [o.mode for o in seen]
    params = LineParams(n_tanks=n)
    simulate(params, structure, load_scenario(scenario, params) if isinstance(scenario, str)
             else scenario, duration_min=duration, before_sample=record)
    return modes


@pytest.mark.parametrize('mode, value, expected', [
    ('stuck', 0.0, 'stuck'), ('stuck', 8.0, 'stuck'), ('lost', None, 'lost'),
    ('spike', 0.5, 'spike'), ('spike', -0.3, 'spike'),
])
def test_lost_stuck_and_spike_are_named_at_the_first_bad_reading(mode, value, expected):
    """Event at 20 min (sample 120): the first faulty reading is sample 121's
    (tank_plant.sensors), and the station names the mode at that sample."""
    event = {'t_min': 20, 'kind': 'sensor', 'target': 2, 'mode': mode}
    if value is not None:
        event['value'] = value
    scenario = parse_scenario({'events': [
        {'t_min': 10, 'kind': 'flow_max', 'target': 3, 'value': 3500}, event,
        {'t_min': 40, 'kind': 'sensor', 'target': 2, 'mode': 'ok'}]}, PARAMS)
    modes = _modes_on(scenario, duration=60)
    assert all(modes[k] == ['ok'] * 3 for k in range(1, 121))
    assert modes[121][1] == expected
    if mode == 'spike':
        assert modes[122][1] == 'ok', 'a spike is one sample; the next reading is taken again'
    else:
        assert all(modes[k][1] == expected for k in range(121, 241))
        assert modes[241] == ['ok'] * 3, 'the restored reading is taken at once'


def test_a_frozen_transmitter_is_named_once_the_mass_balance_moves():
    """throughput_up_sensor_frozen: tank 1 frozen from the reading of sample 31, the TPM
    steps 4500 -> 6000 at sample 60; the predicted rise 1500 G = 0.005 m per sample crosses
    the 0.02 m residual threshold on the 5th sample: named at sample 65 (0.83 min after the
    step). Before the step the level stands still and the frozen reading is the truth."""
    modes = _modes_on('throughput_up_sensor_frozen', duration=80)
    frozen = [k for k, m in modes.items() if m[0] == 'frozen']
    assert min(frozen) == 65, f'frozen named at sample {min(frozen)}'
    assert all(modes[k][0] == 'ok' for k in range(1, 65))
    assert [m[1:] for m in modes.values()] == [['ok', 'ok']] * len(modes)


# --- the closed loop ------------------------------------------------------------------

def _run(structure, scenario, **options):
    s = load_scenario(scenario, PARAMS).with_options(**options)
    record = simulate(PARAMS, structure, s, duration_min=s.duration_min)
    return record, compute_metrics(record)


@pytest.fixture(scope='module')
def mpc_on_noise():
    pytest.importorskip('casadi')
    return _run('mpc', 'q3_plug_noise')[1]


@pytest.mark.slow      # the MPC on the noisy plug: 20 s here
@pytest.mark.parametrize('unmeasured', [False, True])
def test_src_tracking_under_noise_moves_its_valves_no_more_than_3x_the_mpc(mpc_on_noise,
                                                                           unmeasured):
    """Measured defect: on q3_plug_noise (sigma 0.01 m) src_tracking's flows moved
    1,435,550 kg/min in all against the offset-free MPC's 8,827 (160x)."""
    record, m = _run('src_tracking', 'q3_plug_noise', unmeasured=unmeasured)
    tv, mpc_tv = sum(m['flow_total_variation']), sum(mpc_on_noise['flow_total_variation'])
    assert tv <= 3.0 * mpc_tv, f'TV {tv:.0f} against the MPC\'s {mpc_tv:.0f}'
    assert max(m['max_abs_level_dev_m']) <= 0.10, m['max_abs_level_dev_m']
    assert m['tpm_response_min'] is not None and m['tpm_response_min'] <= 3 * DT_MIN + 1e-9
    assert not m['overflow_events'] and not m['dry_events']


@pytest.mark.parametrize('seed, n', [(2, 3), (5, 5)])
def test_src_tracking_under_noise_on_other_seeds_and_lines(seed, n):
    """The same filter on another seed and a 5-tank line: the valves move about 1/80 of what
    they did unfiltered, with the levels held as tightly."""
    params = LineParams(n_tanks=n)
    events = [{'t_min': 10, 'kind': 'flow_max', 'target': n, 'value': 3500}]
    metrics = {}
    for source in ('auto', 'reading'):
        def pv_source(k, control, source=source):
            for station in control.src.stations:
                station.set_pv_source(source)
        scenario = parse_scenario({'events': events, 'noise_m': 0.01, 'seed': seed}, params)
        record = simulate(params, 'src_tracking', scenario, duration_min=200,
                          before_sample=pv_source)
        metrics[source] = compute_metrics(record)
    filtered = sum(metrics['auto']['flow_total_variation'])
    raw = sum(metrics['reading']['flow_total_variation'])
    assert filtered < raw / 40.0, (filtered, raw)
    assert max(metrics['auto']['max_abs_level_dev_m']) <= 0.10


def test_src_tracking_without_noise_is_unchanged_by_the_filter():
    _record, m = _run('src_tracking', 'q3_plug')
    assert max(m['max_abs_level_dev_m']) <= 0.01
    assert sum(m['flow_total_variation']) == pytest.approx(4000.0, abs=1e-6)


@pytest.mark.parametrize('structure', ['src', 'src_bias', 'src_tracking',
                                       pytest.param('mpc', marks=pytest.mark.slow)])
def test_a_stuck_transmitter_during_the_plug_changes_nothing_that_matters(structure):
    """q3_plug_sensor_stuck: tank 2 reads 0 m from 30 to 90 min. The true levels stay where
    the fault-free run keeps them (within 0.3 m of the setpoints, or the fault-free run's own
    deviation for src and src_bias, whose windup on the q3 plug alone is 0.47 and 0.31 m),
    no tank overflows or runs dry, and no flow jumps more than in the fault-free run (the
    return to ok is bumpless)."""
    if structure == 'mpc':
        pytest.importorskip('casadi')
    free, m_free = _run(structure, 'q3_plug')
    fault, m = _run(structure, 'q3_plug_sensor_stuck')
    bound = max(0.3, max(m_free['max_abs_level_dev_m']) + 0.01)
    assert max(m['max_abs_level_dev_m']) <= bound, m['max_abs_level_dev_m']
    assert not m['overflow_events'] and not m['dry_events']
    jump = np.abs(np.diff(np.array(fault.flows), axis=0)).max()
    jump_free = np.abs(np.diff(np.array(free.flows), axis=0)).max()
    assert jump <= jump_free + 1e-6, f'flow jump {jump:.1f} against {jump_free:.1f} fault-free'
    assert_allclose(np.array(fault.levels), np.array(free.levels), rtol=0, atol=0.02,
                    err_msg='the stuck transmitter moved the true levels')
