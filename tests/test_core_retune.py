"""Runtime retunes of the pure controllers: bumpless at the switch, the new tuning after it.

Truth: the PI law (ideal form, backward Euler) worked out by hand; SIMC for the integrating
tank (K_c = -rho A / tau_c, tau_I = 4 tau_c, report appendix B); a station under zero error
holds its applied flows, so a bumpless retune must leave them exactly as they were.
"""
import math

from numpy.testing import assert_allclose
import pytest

from tank_plant.model import LineParams
from tank_src_controllers.pi import PIController
from tank_src_controllers.structures import (SRC_BIAS, SRC_TRACKING, StationInputs,
                                             TankStation)

RHO = 1000.0
DT_MIN = 10.0 / 60.0


@pytest.mark.parametrize('error', [0.0, 0.3, -0.7])
def test_pi_retune_keeps_the_output_and_moves_by_the_new_increment(error):
    """After a retune, the next update for an unchanged error is u_prev + K_new dt/tau_new e."""
    pi = PIController(-16755.0, 12.0, setpoint=4.0)
    for level in (4.2, 4.1, 4.0 - error):
        u_before = pi.update(level, DT_MIN)
    pi.retune(-5000.0, 40.0)
    assert_allclose(pi.last_output, u_before, rtol=0, atol=1e-9,
                    err_msg='the retune itself moved the output')
    u_after = pi.update(4.0 - error, DT_MIN)   # the same error as before the retune
    assert_allclose(u_after, u_before - 5000.0 * DT_MIN / 40.0 * error, rtol=0, atol=1e-9,
                    err_msg='first output after the retune is not the velocity-form increment')
    assert (pi.kc, pi.tau_i_min) == (-5000.0, 40.0)


def test_pi_retune_refuses_bad_tuning_and_keeps_the_old():
    pi = PIController(-1.0, 12.0, setpoint=4.0)
    with pytest.raises(ValueError):
        pi.retune(-1.0, 0.0)
    assert (pi.kc, pi.tau_i_min) == (-1.0, 12.0)


def _inputs(level_m, applied_outlet=4500.0, applied_inlet=4500.0):
    return StationInputs(level_m=level_m, level_setpoint_m=4.0, outlet_max=9000.0,
                         inlet_max=4500.0, downstream_inlet_demand=math.inf,
                         upstream_outlet_offer=math.inf, applied_outlet=applied_outlet,
                         applied_inlet=applied_inlet)


@pytest.mark.parametrize('structure', [SRC_BIAS, SRC_TRACKING])
@pytest.mark.parametrize('tau_c_new', [1.0, 10.0])
def test_station_retune_is_simc_and_bumpless_from_the_applied_flows(structure, tau_c_new):
    params = LineParams(n_tanks=1)
    station = TankStation(1, params, structure)
    area = params.areas_m2[0]
    # Run a few samples at the setpoint so the law has a history, then retune at zero error.
    for _ in range(3):
        before = station.step(_inputs(4.0), DT_MIN)
    station.retune(tau_c_new)
    assert_allclose([station.kc, station.tau_i_min], [-RHO * area / tau_c_new, 4 * tau_c_new],
                    rtol=1e-12, err_msg='retune is not SIMC for the integrating tank')
    assert_allclose(station.law.pi.kc, station.kc, rtol=1e-12, err_msg='law kept its old gain')
    at_switch = station.step(_inputs(4.0, before.outlet_setpoint, before.inlet_setpoint),
                             DT_MIN)
    assert_allclose([at_switch.outlet_setpoint, at_switch.inlet_setpoint],
                    [before.outlet_setpoint, before.inlet_setpoint], rtol=0, atol=1e-9,
                    err_msg='flows jumped at the retune for an unchanged (zero) error')


def test_station_retune_then_error_moves_by_the_new_tunings_increment():
    """With an error at the switch, the first move is K_c^new dt/tau_I^new e, no P kick."""
    params = LineParams(n_tanks=1)
    station = TankStation(1, params, SRC_BIAS)
    for _ in range(3):
        station.step(_inputs(4.0), DT_MIN)
    station.retune(1.0)
    # Level 0.05 m above setpoint: a reading a level can reach in one sample (the station
    # rejects a larger jump as a failed transmitter, tank_plant.level_observer).
    error = -0.05
    out = station.step(_inputs(4.0 - error), DT_MIN)
    # v on the outlet's segment with alpha_1 = 1: the outlet moves exactly as v does.
    expected = 4500.0 + station.kc * DT_MIN / station.tau_i_min * error
    assert_allclose(out.outlet_setpoint, expected, rtol=0, atol=1e-6,
                    err_msg='first move after the retune is not the new integral increment')


def test_station_retune_refuses_a_non_positive_tau_c():
    station = TankStation(1, LineParams(n_tanks=1), SRC_BIAS)
    kc = station.kc
    with pytest.raises(ValueError):
        station.retune(0.0)
    assert station.kc == kc
