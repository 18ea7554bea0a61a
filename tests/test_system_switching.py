"""Bumpless switching between SRC structures.

Truth: a newly active law is seeded so that it reproduces the applied flows with the current
error as its last one, so its first move is its integral increment only:
|dv| = |Kc| dt / tau_I |e_i| per tank (alpha = +-1, so the same bound holds for every MV and,
through the min selectors, for every flow). A jump above that bound is a bump.
The distributed system runs the same switches equal to the simulator
(test_system_lockstep.py::test_lockstep_n5_and_switching_scenario).
"""
import pytest

from tank_plant.model import LineParams
from tank_plant.scenario import parse_scenario
from tank_sim.closed_loop import simulate
from tank_src_controllers.pi import level_pi_tuning

pytestmark = pytest.mark.slow

PLUGS = {'q1_plug': (1, 2250.0), 'q3_plug': (3, 3500.0)}
SWITCH_AT = (20.0, 40.0)


@pytest.mark.parametrize('plug', sorted(PLUGS))
@pytest.mark.parametrize('first,second', [('src_bias', 'src_tracking'),
                                          ('src_tracking', 'src_bias'),
                                          ('src', 'src_tracking')])
@pytest.mark.parametrize('n_tanks', [3, 5])
def test_switch_moves_no_more_than_the_integral_increment(plug, first, second, n_tanks):
    params = LineParams(n_tanks=n_tanks)
    index, value = PLUGS[plug]
    scenario = parse_scenario({'events': [
        {'t_min': 10, 'kind': 'flow_max', 'target': index, 'value': value},
        {'t_min': SWITCH_AT[0], 'kind': 'structure', 'value': second},
        {'t_min': SWITCH_AT[1], 'kind': 'structure', 'value': first}]}, params)
    dt = 10.0 / 60.0
    record = simulate(params, first, scenario, 60.0, dt)
    kc, tau_i = level_pi_tuning(params.areas_m2[0], params.rho_kg_m3)
    for t_switch in SWITCH_AT:
        k = round(t_switch / dt)
        for step in (k, k + 1):  # the switch sample and the one after (bias lag)
            bound = max(abs(kc) * dt / tau_i * abs(h - sp) for h, sp in
                        zip(record.levels[step], record.level_setpoints[step]))
            jump = max(abs(a - b) for a, b in zip(record.flows[step], record.flows[step - 1]))
            if step == k:
                assert jump <= bound + 1e-6, (
                    f'{first}->{second} at {t_switch} min: flow jump {jump:.3f} kg/min above '
                    f'the integral increment {bound:.3f}')
            else:
                # The sample after: the new law's own move, of the same order as the
                # proportional + integral move, never a change of operating point.
                assert jump <= 4 * bound + 1e-6, (
                    f'{first}->{second}: jump {jump:.3f} kg/min one sample after the switch')
