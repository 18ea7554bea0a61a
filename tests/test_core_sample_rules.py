"""The supervisor's and the plant's per-sample rules (tank_supervisor.supervision,
tank_plant.plant_loop), as their nodes and the in-process simulator run them.

Truth: the scenario format (an event fires at the first sample at or after its time), the
commands' table (tank_plant.commands), the mass balance, and an uninterrupted run for the
checkpoints.
"""
import json

import pytest

from tank_msgs_py import codec, contract
from tank_msgs_py.contract import Structure
from tank_plant.model import LineParams
from tank_plant.scenario import load_scenario, Scenario
from tank_supervisor.supervision import Supervision

PARAMS = LineParams()
LIMITS = codec.LineLimits.of(PARAMS)
DT_MIN = 10.0 / 60.0


def run(supervision, samples, start=0):
    return [(supervision.sample(k, DT_MIN), supervision.conditions, supervision.disturbances)
            for k in range(start, start + samples)]


def test_a_measured_plug_reaches_both_an_unmeasured_one_the_plant_alone():
    measured = Supervision(PARAMS, load_scenario('q3_plug', PARAMS), Structure.SRC_TRACKING)
    unmeasured = Supervision(PARAMS, load_scenario('q3_plug', PARAMS), Structure.SRC_TRACKING,
                             unmeasured=True)
    plug_k = int(round(load_scenario('q3_plug', PARAMS).events[0].t_min / DT_MIN))
    for supervision, told in ((measured, 3500.0), (unmeasured, 9000.0)):
        steps = run(supervision, plug_k + 1)
        assert [s[0].fired for s in steps[:plug_k]] == [()] * plug_k
        assert len(steps[plug_k][0].fired) == 1
        assert steps[plug_k - 1][2].flow_maxima[3] == 9000.0
        assert steps[plug_k][2].flow_maxima[3] == 3500.0, 'the plant did not get the plug'
        assert steps[plug_k][1].flow_maxima[3] == told


def test_a_command_applies_at_the_next_sample_after_the_scenario_events():
    supervision = Supervision(PARAMS, Scenario('none', ()), Structure.SRC_BIAS)
    run(supervision, 3)
    event = supervision.command(contract.CMD_FLOW_MAX, [2.0, 2500.0], LIMITS)
    assert supervision.conditions.flow_maxima[2] == 9000.0, 'applied before the sample'
    (changes, conditions, disturbances), = run(supervision, 1, start=3)
    assert changes.commands == (event,) and conditions.flow_maxima[2] == 2500.0
    assert disturbances.flow_maxima[2] == 2500.0
    with pytest.raises(codec.InvalidMessage):
        supervision.command(contract.CMD_FLOW_MAX, [2.0, 1e6], LIMITS)
    assert supervision.pending == [], 'a refused command was queued'


def test_the_mpc_falls_back_once_from_the_next_sample_and_only_from_the_mpc():
    supervision = Supervision(PARAMS, Scenario('none', ()), Structure.MPC,
                              fallback=Structure.SRC_TRACKING)
    run(supervision, 2)
    assert supervision.fall_back() and not supervision.fall_back(), 'queued twice'
    assert supervision.conditions.structure == Structure.MPC
    (changes, conditions, _), = run(supervision, 1, start=2)
    assert changes.structure_before == Structure.MPC
    assert conditions.structure == Structure.SRC_TRACKING
    assert not supervision.fall_back(), 'fell back from an SRC structure'
    assert not Supervision(PARAMS, Scenario('none', ()), Structure.MPC).fall_back(), \
        'fell back without a fallback'


#: Samples past the moving bottleneck's last event (200 min).
END_K = 1300


@pytest.mark.parametrize('stop_k', [1, 60, 700, 1250])
def test_a_restored_supervision_continues_as_the_uninterrupted_one(stop_k):
    scenario = load_scenario('moving_bottleneck', PARAMS)

    def started():
        """A supervision run to the stop, with a command queued there."""
        supervision = Supervision(PARAMS, scenario, Structure.SRC_TRACKING)
        before = run(supervision, stop_k)
        supervision.command(contract.CMD_LEVEL_SETPOINT, [2.0, 4.5], LIMITS)
        return supervision, before
    reference, _ = started()
    expected = [(c, d) for _, c, d in run(reference, END_K - stop_k, start=stop_k)]
    assert expected[0][0].level_setpoints[1] == 4.5
    first, _ = started()
    saved = json.loads(json.dumps(first.state()))                    # as the checkpoint file
    second = Supervision(PARAMS, scenario, Structure.SRC_TRACKING)
    second.restore(saved)
    got = [(c, d) for _, c, d in run(second, END_K - stop_k, start=stop_k)]
    assert got == expected
    assert second.player.fired == reference.player.fired == len(scenario.events)


# --- the plant's per-sample rule (tank_plant.plant_loop) ------------------------------------

def plant_run(loop, supervision, start, samples, setpoints):
    """Readings and delivered flows of ``samples`` samples from sample ``start``."""
    out = []
    for k in range(start, start + samples):
        supervision.sample(k, DT_MIN)
        reading = loop.reading()
        result = loop.step(setpoints(k), supervision.disturbances)
        out.append((reading, tuple(result.applied_flows_kg_min)))
    return out


@pytest.mark.parametrize('stop_k', [0, 7, 30])
def test_a_restored_plant_loop_continues_as_the_uninterrupted_one(stop_k):
    """A leak, a plug and a frozen transmitter in force across the restart (the scenario's
    events at 1, 2 and 3 min): the readings and flows go on as without the restart."""
    from tank_plant.model import LevelNoise
    from tank_plant.plant_loop import PlantLoop
    from tank_plant.scenario import Event
    scenario = Scenario('faults', (Event(1.0, 'leak', 2, 300.0),
                                   Event(2.0, 'flow_max', 3, 3500.0),
                                   Event(3.0, 'sensor', 1, 0.0, True, 'frozen')))

    def setpoints(k):
        return [4500.0 + 10.0 * k, 4500.0, 4400.0, 4600.0]

    def fresh():
        return (PlantLoop(PARAMS, 10.0, LevelNoise(0.01, 3)),
                Supervision(PARAMS, scenario, Structure.SRC_TRACKING))
    loop, supervision = fresh()
    expected = plant_run(loop, supervision, 0, 60, setpoints)
    loop, supervision = fresh()
    plant_run(loop, supervision, 0, stop_k, setpoints)
    saved = json.loads(json.dumps({'plant': loop.state(), 'supervisor': supervision.state()}))
    loop, supervision = fresh()
    loop.restore(saved['plant'])
    supervision.restore(saved['supervisor'])
    assert loop.k == stop_k and loop.t_s == stop_k * 10.0
    got = plant_run(loop, supervision, stop_k, 60 - stop_k, setpoints)
    assert got == expected[stop_k:]


def test_the_plant_loop_keeps_the_mass_balance():
    """Truth: d(mass)/dt = q_0 - q_N - leaks over every sample (no overflow, no dry tank)."""
    from tank_plant.model import LevelNoise
    from tank_plant.plant_loop import PlantLoop
    from tank_plant.scenario import Disturbances
    loop = PlantLoop(PARAMS, 10.0, LevelNoise(0.0, 0))
    leaks = (0.0, 250.0, 0.0)
    disturbances = Disturbances((9000.0, 9000.0, 9000.0, 3500.0), leaks)
    for k in range(30):
        before = loop.line.mass_kg()
        applied = loop.step([4800.0, 4700.0, 4600.0, 4500.0], disturbances).applied_flows_kg_min
        assert applied[3] == 3500.0, 'the plug did not limit q3'
        assert loop.applied_maxima[3] == 3500.0
        expected = (applied[0] - applied[3] - sum(leaks)) * DT_MIN
        assert loop.line.mass_kg() - before == pytest.approx(expected, rel=1e-12, abs=1e-6)
    assert loop.reading().applied_kg_min == tuple(applied)
