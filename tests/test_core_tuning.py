"""SIMC tuning, split-range design and mapping, and the PI controller.

Sources of truth:

* report appendix B (eqs. 39-50): k' = 1/(rho A) = 1.81e-5 m/kg with A = 55.2655 m^2,
  K_c = -1.84e4 (kg/min)/m, tau_I = 12 min for tau_c = 3 min, theta = 0;
* report section 2.5 (eqs. 19-21): SIMC for an integrating process;
* report section 2.2 (eqs. 1-4) and section 3.3 (eqs. 24-29, figure 10): the seven-step
  split-range design; section 3.4 (figure 11): the bias update moves MV2's maximum, the slope
  stays;
* the PI law itself (ideal form, backward Euler), with the expected numbers worked out by
  hand in each test.
"""
import math

import numpy as np
from numpy.testing import assert_allclose
import pytest

from tank_plant.model import LineParams, REPORT_TUNING_AREA_M2
from tank_src_controllers.pi import level_pi_tuning, PIController, simc_integrating
from tank_src_controllers.split_range import design_split_range, SplitRangeBlock
from tank_src_controllers.structures import TankStation

#: Its tests share a module-scoped fixture: one xdist worker builds it (conftest.py).
pytestmark = pytest.mark.xdist_group('test_core_tuning')

RHO = 1000.0
OUR_AREA_M2 = math.pi * 4.0 ** 2          # 8 m diameter (report section 3.2)
V_RANGE = (-4500.0, 13500.0)              # report section 3.3, step 1
MV_BOUNDS = [(0.0, 9000.0), (0.0, 9000.0)]  # step 2


# ----------------------------------------------------------------------------------------
# SIMC (report appendix B)
# ----------------------------------------------------------------------------------------

def test_plant_gain_k_prime_matches_eq_46_and_48():
    """k'_1 = 1/(rho A) = 1.81e-5 m/kg (eq. 46), k'_2 = -1.81e-5 (eq. 48), 3 sig. digits."""
    params = LineParams(n_tanks=1, areas_m2=(REPORT_TUNING_AREA_M2,))
    b = params.flow_to_level_rate()
    # The report's value is rounded to 3 significant digits: half a unit of the last digit.
    assert_allclose(b[0][0], 1.81e-5, rtol=0, atol=0.005e-5,
                    err_msg='k\'_1 (inlet -> level) differs from report eq. 46')
    assert_allclose(b[0][1], -1.81e-5, rtol=0, atol=0.005e-5,
                    err_msg='k\'_2 (outlet -> level) differs from report eq. 48')
    assert_allclose(b[0][0], 1.0 / (RHO * REPORT_TUNING_AREA_M2), rtol=1e-12,
                    err_msg='k\' is not 1/(rho A)')


def test_simc_reproduces_report_appendix_b():
    """K_c = -1.84e4 (3 significant digits, eq. 49) and tau_I = 12 min (eq. 50)."""
    kc, tau_i = level_pi_tuning(REPORT_TUNING_AREA_M2, RHO, tau_c_min=3.0, theta_min=0.0)
    assert_allclose(kc, -1.84e4, rtol=0, atol=0.005e4,
                    err_msg='SIMC K_c with the report\'s area is not -1.84e4 (eq. 49)')
    assert_allclose(tau_i, 12.0, rtol=0, atol=1e-12, err_msg='tau_I is not 12 min (eq. 50)')
    # Same numbers through the generic integrating rule with k'_2 of eq. 48.
    kc2, tau_i2 = simc_integrating(-1.0 / (RHO * REPORT_TUNING_AREA_M2), 3.0, 0.0)
    assert_allclose([kc2, tau_i2], [kc, tau_i], rtol=1e-12,
                    err_msg='level_pi_tuning disagrees with simc_integrating(k\'_2)')


@pytest.mark.parametrize('k_prime, tau_c, theta, kc_expected, tau_i_expected', [
    # eqs. 20-21 by hand: K_c = 1/(k' (tau_c + theta)), tau_I = 4 (tau_c + theta)
    (1.0e-4, 3.0, 0.0, 1.0 / (1.0e-4 * 3.0), 12.0),
    (-1.0e-4, 3.0, 0.0, -1.0 / (1.0e-4 * 3.0), 12.0),
    (2.0e-5, 2.0, 1.0, 1.0 / (2.0e-5 * 3.0), 12.0),
    (-1.0 / (RHO * OUR_AREA_M2), 3.0, 0.0, -RHO * OUR_AREA_M2 / 3.0, 12.0),
    (0.5, 1.0, 0.5, 1.0 / (0.5 * 1.5), 6.0),
])
def test_simc_integrating_rule(k_prime, tau_c, theta, kc_expected, tau_i_expected):
    kc, tau_i = simc_integrating(k_prime, tau_c, theta)
    assert_allclose([kc, tau_i], [kc_expected, tau_i_expected], rtol=1e-12,
                    err_msg=f'SIMC eqs. 20-21 for k\'={k_prime}, tau_c={tau_c}, theta={theta}')


def test_our_tuning_for_an_8_m_tank():
    """A = pi*16 m^2: K_c = -rho A / 3 = -16755 (kg/min)/m, tau_I = 12 min."""
    kc, tau_i = level_pi_tuning(OUR_AREA_M2, RHO)
    assert_allclose(kc, -RHO * OUR_AREA_M2 / 3.0, rtol=1e-12, err_msg='our K_c')
    assert_allclose(kc, -16755.16, rtol=0, atol=0.01, err_msg='our K_c (numeric)')
    assert_allclose(tau_i, 12.0, rtol=1e-12, err_msg='our tau_I')


@pytest.mark.parametrize('area, kc_expected', [
    (None, -RHO * OUR_AREA_M2 / 3.0),            # the station tunes for its own tank
    (REPORT_TUNING_AREA_M2, -RHO * REPORT_TUNING_AREA_M2 / 3.0),   # report's tuning area
])
def test_station_uses_simc_tuning_and_equal_src_gain(area, kc_expected):
    station = TankStation(1, LineParams(), area_for_tuning_m2=area)
    assert_allclose([station.kc, station.tau_i_min], [kc_expected, 12.0], rtol=1e-12,
                    err_msg='station tuning is not SIMC for the integrating tank')
    # Equal MV gains of opposite sign -> alpha = (1, -1), the SRC gain is the MV1 gain.
    assert_allclose(station.design.alphas, (1.0, -1.0), rtol=1e-12,
                    err_msg='station split-range slopes')
    assert_allclose(station.design.kc, kc_expected, rtol=1e-12, err_msg='station SRC gain')


@pytest.mark.parametrize('k_prime, tau_c, theta', [
    (0.0, 3.0, 0.0), (math.inf, 3.0, 0.0), (math.nan, 3.0, 0.0),
    (1e-5, 0.0, 0.0), (1e-5, -3.0, 1.0),
])
def test_simc_refuses_bad_arguments(k_prime, tau_c, theta):
    with pytest.raises(ValueError):
        simc_integrating(k_prime, tau_c, theta)


# ----------------------------------------------------------------------------------------
# Split-range design (report eqs. 1-4, 24-29)
# ----------------------------------------------------------------------------------------

@pytest.mark.parametrize('kc_mv1', [
    -1.84e4,                       # report appendix B
    -RHO * OUR_AREA_M2 / 3.0,      # our tank
    -1.0, 2.5e3,                   # the design does not depend on the gain's size or sign
])
def test_seven_step_design_reproduces_eqs_24_to_29(kc_mv1):
    design = design_split_range(V_RANGE, MV_BOUNDS, [kc_mv1, -kc_mv1])
    assert_allclose(design.alphas, (1.0, -1.0), rtol=1e-12,
                    err_msg='alpha1 = 1, alpha2 = -1 (eq. 27)')
    # s_0 = v_min, v* = -4500 + 9000/1 = 4500 (eqs. 28-29), s_2 = v_max.
    assert_allclose(design.split_values, (-4500.0, 4500.0, 13500.0), rtol=0, atol=1e-9,
                    err_msg='split value v* = 4500 (eq. 29)')
    # eq. 3: K_C,1 = alpha_1 K_C with alpha_1 = 1 -> the SRC gain equals the MV gain.
    assert_allclose(design.kc, kc_mv1, rtol=1e-12, err_msg='SRC gain K_C (eq. 3)')
    # eq. 1 holds: the v range is covered by the MV spans over |alpha|.
    assert_allclose(sum((hi - lo) / abs(a) for (lo, hi), a in zip(MV_BOUNDS, design.alphas)),
                    V_RANGE[1] - V_RANGE[0], rtol=1e-12, err_msg='eq. 1')


def test_design_with_unequal_gains_follows_eqs_1_3_4():
    """By hand: MV gains (-2, 1), MV spans 9000 and 4500, v in [0, 9000].

    eq. 3: alpha_i = K_C,i / K_C; eq. 1: 9000 = 9000 |K_C| / 2 + 4500 |K_C| -> |K_C| = 1,
    K_C takes MV1's sign: K_C = -1, alpha = (2, -1); eq. 4: v*_1 = 0 + 9000/2 = 4500,
    s_2 = 4500 + 4500/1 = 9000 = v_max.
    """
    design = design_split_range((0.0, 9000.0), [(0.0, 9000.0), (0.0, 4500.0)], [-2.0, 1.0])
    assert_allclose(design.kc, -1.0, rtol=1e-12, err_msg='K_C (eqs. 1 and 3)')
    assert_allclose(design.alphas, (2.0, -1.0), rtol=1e-12, err_msg='slopes (eq. 3)')
    assert_allclose(design.split_values, (0.0, 4500.0, 9000.0), rtol=0, atol=1e-9,
                    err_msg='split values (eq. 4)')


@pytest.mark.parametrize('v_range, bounds, gains', [
    ((1.0, 1.0), MV_BOUNDS, [1.0, -1.0]),             # empty v range
    ((2.0, 1.0), MV_BOUNDS, [1.0, -1.0]),
    (V_RANGE, MV_BOUNDS, [1.0]),                      # one gain per MV
    (V_RANGE, [], []),                                # no MV
    (V_RANGE, MV_BOUNDS, [0.0, -1.0]),                # zero gain
    (V_RANGE, MV_BOUNDS, [math.inf, -1.0]),           # infinite gain
    (V_RANGE, [(0.0, 0.0), (0.0, 9000.0)], [1.0, -1.0]),   # empty MV range
])
def test_design_refuses_bad_arguments(v_range, bounds, gains):
    with pytest.raises(ValueError):
        design_split_range(v_range, bounds, gains)


# ----------------------------------------------------------------------------------------
# Split-range mapping (figures 10 and 11)
# ----------------------------------------------------------------------------------------

@pytest.fixture(scope='module')
def block():
    return SplitRangeBlock(design_split_range(V_RANGE, MV_BOUNDS, [-1.84e4, 1.84e4]))


@pytest.mark.parametrize('v, mv1, mv2', [
    # Figure 10: MV1 (outlet) rises 0 -> 9000 over [-4500, 4500], then MV2 (inlet) falls
    # 9000 -> 0 over [4500, 13500]; slopes +1 and -1.
    (-4500.0, 0.0, 9000.0),
    (0.0, 4500.0, 9000.0),        # the nominal point: outlet 4500, inlet unrestricted
    (4500.0, 9000.0, 9000.0),     # the split value
    (9000.0, 9000.0, 4500.0),
    (13500.0, 9000.0, 0.0),
    (-6000.0, 0.0, 9000.0),       # outside the range: clipped to the MV bounds
    (15000.0, 9000.0, 0.0),
])
def test_mapping_reproduces_figure_10(block, v, mv1, mv2):
    assert_allclose(block.outputs(v), (mv1, mv2), rtol=0, atol=1e-9,
                    err_msg=f'figure 10 at v = {v}')


@pytest.mark.parametrize('mv2_max, v, mv1, mv2', [
    # Figure 11: MV2's maximum moved to the manual setpoint (4500), slope -1 kept: MV2 starts
    # falling from 4500 at the split, reaches 0 at v = 4500 + 4500 = 9000.
    (4500.0, 0.0, 4500.0, 4500.0),
    (4500.0, 4500.0, 9000.0, 4500.0),
    (4500.0, 6750.0, 9000.0, 2250.0),
    (4500.0, 9000.0, 9000.0, 0.0),
    (4500.0, 13500.0, 9000.0, 0.0),
    (3500.0, 5500.0, 9000.0, 2500.0),
    (9000.0, 9000.0, 9000.0, 4500.0),   # maximum at its design value: figure 10 again
])
def test_bias_update_reproduces_figure_11(block, mv2_max, v, mv1, mv2):
    assert_allclose(block.outputs(v, mv_max=(9000.0, mv2_max)), (mv1, mv2), rtol=0, atol=1e-9,
                    err_msg=f'figure 11 with MV2 max {mv2_max} at v = {v}')


def test_split_max_moves_the_split_values_with_the_available_ranges(block):
    """Generalised split range: eq. 4 with the available maxima (3500, 4500).

    s_1 = -4500 + 3500/1 = -1000, s_2 = -1000 + 4500/1 = 3500.
    """
    assert_allclose(block.segment_starts((3500.0, 4500.0)), (-4500.0, -1000.0, 3500.0),
                    rtol=0, atol=1e-9, err_msg='split values for the available ranges')
    limits = (3500.0, 4500.0)
    table = {-4500.0: (0.0, 4500.0), -2750.0: (1750.0, 4500.0), -1000.0: (3500.0, 4500.0),
             1250.0: (3500.0, 2250.0), 3500.0: (3500.0, 0.0)}
    for v, expected in table.items():
        assert_allclose(block.outputs(v, limits, limits), expected, rtol=0, atol=1e-9,
                        err_msg=f'generalised split range at v = {v}')


@pytest.mark.parametrize('mv_max, split_max, v', [
    # default block, MV1 segment and MV2 segment
    (None, None, -4000.0), (None, None, 0.0), (None, None, 4000.0),
    (None, None, 5000.0), (None, None, 9000.0), (None, None, 13000.0),
    # bias update (figure 11): MV2 acts on [4500, 9000]
    ((9000.0, 4500.0), None, -1000.0), ((9000.0, 4500.0), None, 5000.0),
    ((9000.0, 4500.0), None, 8900.0),
    # available ranges (3500, 4500): segments [-4500, -1000] and [-1000, 3500]
    ((3500.0, 4500.0), (3500.0, 4500.0), -3000.0), ((3500.0, 4500.0), (3500.0, 4500.0), -1500.0),
    ((3500.0, 4500.0), (3500.0, 4500.0), 0.0), ((3500.0, 4500.0), (3500.0, 4500.0), 3400.0),
])
def test_inverse_of_outputs_is_identity_on_each_segment(block, mv_max, split_max, v):
    applied = block.outputs(v, mv_max, split_max)
    assert_allclose(block.inverse(applied, mv_max, split_max), v, rtol=0, atol=1e-9,
                    err_msg=f'inverse(outputs(v)) != v for v = {v}, limits {mv_max}, {split_max}')


def test_inverse_with_all_mvs_at_rest_is_the_range_start(block):
    assert_allclose(block.inverse((0.0, 9000.0)), -4500.0, rtol=0, atol=1e-9,
                    err_msg='both MVs at rest -> v = v_min')


# ----------------------------------------------------------------------------------------
# PI controller
# ----------------------------------------------------------------------------------------

KC, TAU_I, DT = 2.0, 4.0, 1.0


def test_pi_update_is_ideal_form_backward_euler():
    """u_k = Kc e_k + I_k, I_k = I_{k-1} + Kc dt/tauI e_k, e = r - y (by hand)."""
    pi = PIController(KC, TAU_I, setpoint=1.0)
    outputs = [pi.update(y, DT) for y in (0.0, 0.5, 2.0)]
    # e = 1, 0.5, -1; I = 0.5, 0.75, 0.25; u = 2.5, 1.75, -1.75
    assert_allclose(outputs, [2.5, 1.75, -1.75], rtol=1e-12, err_msg='PI outputs')
    assert_allclose(pi.components, (-2.0, 0.25), rtol=1e-12, err_msg='(P, I) components')


def test_conditional_integration_freezes_integrator_while_saturated_pushing_out():
    """At the upper limit with a positive error the integrator keeps its value; as soon as
    the error turns, the output leaves the limit at once (no windup to unwind)."""
    pi = PIController(KC, TAU_I, setpoint=0.0, output_limits=(-10.0, 10.0), integral=9.0)
    # e = 3: I would become 9 + 1.5 = 10.5, u = 16.5 > 10 and pushing out -> frozen at 9.
    for _ in range(5):
        u = pi.update(-3.0, DT)
        assert_allclose([u, pi.integral], [10.0, 9.0], rtol=1e-12,
                        err_msg='saturated output or integrator moved while pushing out')
    # e = -1: integration resumes (I = 9 - 0.5 = 8.5), u = -2 + 8.5 = 6.5 below the limit.
    u = pi.update(1.0, DT)
    assert_allclose([u, pi.integral], [6.5, 8.5], rtol=1e-12,
                    err_msg='controller did not leave the limit at once when the error turned')


def test_conditional_integration_at_lower_limit():
    pi = PIController(KC, TAU_I, setpoint=0.0, output_limits=(0.0, 100.0), integral=1.0)
    # e = -4: increment -2, u = -8 - 1 < 0 pushing out -> I frozen at 1, output 0.
    for _ in range(3):
        assert_allclose(pi.update(4.0, DT), 0.0, rtol=0, atol=1e-12, err_msg='lower limit')
        assert_allclose(pi.integral, 1.0, rtol=1e-12, err_msg='integrator wound down')


def test_saturated_output_integrates_when_the_increment_pulls_back_in():
    """Above the upper limit with a negative error: the increment moves the output back in,
    so it is integrated (conditional integration freezes only what pushes further out)."""
    pi = PIController(KC, TAU_I, setpoint=0.0, output_limits=(-10.0, 10.0), integral=20.0)
    # e = -1: increment -0.5, I = 19.5, u = -2 + 19.5 = 17.5 -> output clamped to 10.
    u = pi.update(1.0, DT)
    assert_allclose([u, pi.integral], [10.0, 19.5], rtol=1e-12,
                    err_msg='an increment pulling back in must be integrated')


def test_constant_error_drives_the_output_to_its_limit():
    """Integral action: with a persistent error the output must keep moving until it is at
    its limit. By hand: e = 3, increments 1.5 -> u = 7.5, 9, then the limit 10."""
    pi = PIController(KC, TAU_I, setpoint=0.0, output_limits=(-10.0, 10.0))
    outputs = [pi.update(-3.0, DT) for _ in range(6)]
    assert_allclose(outputs[:2], [7.5, 9.0], rtol=1e-12, err_msg='first two outputs')
    assert_allclose(outputs[-1], 10.0, rtol=1e-12,
                    err_msg='constant error but the output stalled below its limit')


@pytest.mark.parametrize('errors, applied', [
    ((1.0, 0.5), 3.0),
    ((-2.0, 1.0), -7.0),
    ((0.0, 0.0), 4.0),
    ((0.3, 0.3), 0.0),
])
def test_track_makes_next_output_applied_plus_velocity_increment(errors, applied):
    """After track(u_applied), u_k = u_applied + Kc (e_k - e_{k-1}) + Kc dt/tauI e_k."""
    e_prev, e_next = errors
    pi = PIController(KC, TAU_I, setpoint=0.0)
    pi.update(-e_prev, DT)
    pi.track(applied)
    assert_allclose(pi.last_output, applied, rtol=1e-12, err_msg='tracked output')
    u = pi.update(-e_next, DT)
    expected = applied + KC * (e_next - e_prev) + KC * DT / TAU_I * e_next
    assert_allclose(u, expected, rtol=1e-12, atol=1e-12, err_msg='velocity-form increment')


def test_reset_is_bumpless():
    """reset(u, y) then update(y): only the integral increment, no proportional kick."""
    pi = PIController(-1.84e4, 12.0, setpoint=4.0, output_limits=(-4500.0, 13500.0),
                      integral=12345.0)
    pi.reset(1000.0, measurement=4.1)
    assert_allclose(pi.last_output, 1000.0, rtol=1e-12, err_msg='output after reset')
    u = pi.update(4.1, 1.0 / 6.0)
    # e = -0.1: 1000 + (-1.84e4)(1/6)/12 (-0.1) = 1000 + 25.555...
    assert_allclose(u, 1000.0 + 1.84e4 * 0.1 / 72.0, rtol=1e-12, err_msg='bumpless first move')


@pytest.mark.parametrize('kwargs', [
    dict(kc=math.nan, tau_i_min=12.0, setpoint=4.0),
    dict(kc=math.inf, tau_i_min=12.0, setpoint=4.0),
    dict(kc=1.0, tau_i_min=0.0, setpoint=4.0),
    dict(kc=1.0, tau_i_min=-12.0, setpoint=4.0),
    dict(kc=1.0, tau_i_min=math.inf, setpoint=4.0),
    dict(kc=1.0, tau_i_min=12.0, setpoint=4.0, output_limits=(10.0, 0.0)),
])
def test_pi_refuses_bad_arguments(kwargs):
    with pytest.raises(ValueError):
        PIController(**kwargs)


def test_pi_refuses_inverted_limits_later():
    pi = PIController(1.0, 1.0, 0.0)
    with pytest.raises(ValueError):
        pi.output_limits = (1.0, -1.0)


def test_repr_round_trips():
    pi = PIController(-1.84e4, 12.0, 4.0, (-4500.0, 13500.0), integral=17.5)
    clone = eval(repr(pi), {'PIController': PIController})  # noqa: S307 - our own repr
    assert (clone.kc, clone.tau_i_min, clone.setpoint, clone.output_limits, clone.integral) \
        == (pi.kc, pi.tau_i_min, pi.setpoint, pi.output_limits, pi.integral)


def test_numpy_inputs_are_accepted():
    """Measurements arrive as numpy floats from the simulator and tests."""
    pi = PIController(KC, TAU_I, setpoint=1.0)
    assert_allclose(pi.update(np.float64(0.0), np.float64(DT)), 2.5, rtol=1e-12,
                    err_msg='numpy float input')
