"""The line's alarms on the shipped scenarios, in process (tank_sim.closed_loop with alarms).

Must hold (issue 21), per structure ``src_tracking`` and ``mpc`` on every shipped scenario:
no alarm flood, no chattering or stale alarm, and the priority mix within the guideline
(tank_alarms.kpi.within_guideline). Then, with physics as the truth:

* **overflow**: ``pi_outlet`` on the q3 plug fills tank 3 at the constant net inflow the plug
  leaves it (4500 - 3500 kg/min over rho A = 1000 kg/m^3 * 16 pi m^2: 1.99 cm/min) until it
  overflows. The predicted time to full is then the true one (within a sample), so
  ``overflow_predicted`` must come its limit (15 min) less its on delay, and up to a sample
  more, before the overflow event (tank_alarms.doc.overflow_case: the numbers docs/alarms.md
  states);
* **sensor faults**: the stuck transmitter (tank 2 reads 0 m from 30 to 90 min) and the frozen
  one (tank 1 holds its reading from 5 to 65 min) raise the transmitter alarm of that tank and
  nothing else about it: its level alarms are suppressed by design while its reading is bad.
  A frozen reading is found only once the level moves (tank_plant.level_observer); where the
  line holds tank 1's level still (the MPC moves q0 and q1 together), no alarm is right, and
  the truth says so: the true level stayed within the frozen threshold of the held reading.
"""
from concurrent.futures import ProcessPoolExecutor
import math
import multiprocessing
import re

import pytest

from tank_alarms.doc import (DT_MIN, overflow_case, OVERFLOW_SCENARIO, OVERFLOW_STRUCTURE,
                             OVERFLOW_TANK)
from tank_alarms.kpi import alarm_kpis, annunciations, within_guideline
from tank_alarms.table import alarm_id, OVERFLOW_PREDICTED
from tank_plant.level_observer import FROZEN_THRESHOLD_M
from tank_plant.model import LineParams
from tank_plant.scenario import available_scenarios, load_scenario
from tank_sim.closed_loop import simulate

#: Its tests share a module-scoped fixture: one xdist worker builds it (conftest.py).
pytestmark = pytest.mark.xdist_group('test_core_alarm_scenarios')

PARAMS = LineParams()
SCENARIOS = available_scenarios()


def run(structure, scenario):
    return simulate(PARAMS, structure, load_scenario(scenario, PARAMS), alarms=True)


def guideline_of(record):
    return within_guideline(alarm_kpis(record.alarms, len(record) * record.dt_min))


@pytest.mark.parametrize('scenario', SCENARIOS)
def test_src_tracking_alarms_stay_within_the_guideline(scenario):
    record = run('src_tracking', scenario)
    assert guideline_of(record) == [], [(e['t_min'], e['id'], e['state'])
                                        for e in annunciations(record.alarms)]


@pytest.fixture(scope='module')
def mpc_runs():
    """Every scenario on the MPC (~10 s each): two at a time, in spawned workers."""
    context = multiprocessing.get_context('spawn')
    with ProcessPoolExecutor(max_workers=2, mp_context=context) as pool:
        records = pool.map(run, ['mpc'] * len(SCENARIOS), SCENARIOS)
        return dict(zip(SCENARIOS, records))


@pytest.mark.slow
@pytest.mark.parametrize('scenario', SCENARIOS)
def test_mpc_alarms_stay_within_the_guideline(scenario, mpc_runs):
    record = mpc_runs[scenario]
    assert guideline_of(record) == [], [(e['t_min'], e['id'], e['state'])
                                        for e in annunciations(record.alarms)]


def test_overflow_is_predicted_its_limit_ahead_on_pi_outlet():
    record = run(OVERFLOW_STRUCTURE, OVERFLOW_SCENARIO)
    assert record.dt_min == pytest.approx(DT_MIN)      # the sample time docs/alarms.md has
    tank = OVERFLOW_TANK
    overflows = [e for e in record.events if e['kind'] == 'overflow' and e['tank'] == tank]
    assert overflows, 'pi_outlet on the q3 plug overflows tank 3 (the truth of this test)'
    predicted = [e for e in annunciations(record.alarms)
                 if e['id'] == alarm_id(OVERFLOW_PREDICTED, tank)]
    assert len(predicted) == 1, record.alarms
    lead_min = overflows[0]['t_min'] - predicted[0]['t_min']
    case = overflow_case(PARAMS, record.dt_min)
    print(f'overflow_predicted:{tank} at {predicted[0]["t_min"]:.2f} min, the overflow at '
          f'{overflows[0]["t_min"]:.2f} min: {lead_min:.2f} min ahead')
    earliest, latest = case.lead_min
    assert earliest - 1e-6 <= lead_min <= latest + 1e-6, (lead_min, case)
    # The rate it read is the physics': the plug's 1000 kg/min over the tank's area ...
    assert case.inflow_kg_min == pytest.approx(1000.0)
    rate_cm_min = 100.0 * case.inflow_kg_min / (PARAMS.rho_kg_m3 * PARAMS.areas_m2[tank - 1])
    assert rate_cm_min == pytest.approx(case.rate_cm_min)
    assert f'{rate_cm_min:+.2f} cm/min' in predicted[0]['text'], predicted[0]['text']
    # ... and its time to full the true one, within a sample.
    said_min = float(re.search(r'full in ([0-9.]+) min', predicted[0]['text']).group(1))
    assert abs(said_min - lead_min) <= record.dt_min, (said_min, lead_min)


def about_tank(record, tank):
    return sorted({e['id'] for e in annunciations(record.alarms) if e['tank'] == tank})


#: The MPC's runs take ~10 s each: in the full suite only.
STRUCTURES = ['src_tracking', pytest.param('mpc', marks=pytest.mark.slow)]


@pytest.mark.parametrize('structure', STRUCTURES)
def test_a_stuck_transmitter_raises_exactly_its_alarm(structure):
    record = run(structure, 'q3_plug_sensor_stuck')
    assert about_tank(record, 2) == ['transmitter_bad:2'], record.alarms
    assert about_tank(record, 1) == about_tank(record, 3) == []
    bad = [e for e in record.alarms if e['id'] == 'transmitter_bad:2']
    assert 30.0 <= bad[0]['t_min'] <= 30.0 + 3 * record.dt_min, bad


@pytest.mark.parametrize('structure', STRUCTURES)
def test_a_frozen_transmitter_raises_exactly_its_alarm_once_the_level_moves(structure):
    record = run(structure, 'throughput_up_sensor_frozen')
    assert about_tank(record, 2) == about_tank(record, 3) == []
    found = about_tank(record, 1)
    if found:
        assert found == ['transmitter_bad:1'], record.alarms
        return
    # Not found: then there was nothing to find, the true level stood by the held reading.
    k0, k1 = (int(round(t / record.dt_min)) for t in (5.0, 65.0))
    held = record.measured_levels[k0 + 1][0]
    moved = max(abs(row[0] - held) for row in record.levels[k0 + 1:k1])
    assert moved <= FROZEN_THRESHOLD_M, f'tank 1 moved {moved:.4f} m unseen'
    assert not math.isnan(held)
