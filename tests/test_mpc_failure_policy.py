"""Failure policy of LineMpc: fallback to the last good plan, counting, ``failed``.

Truth: the policy itself (tank_mpc.controller): a failed or over-budget solve applies row i
of the last good plan i samples after it (clipped to the current bounds), counts consecutive
failures and reports ``failed`` once ``failures_until_failed`` are reached in a row.
"""
import math

import numpy as np
from numpy.testing import assert_allclose

from tank_mpc import LineMpc, MpcSettings
from mpc_runs import run_mpc
from tank_mpc.problem import Plan
from tank_plant.model import LineParams

NOMINAL = ([4.0] * 3, [4500.0] * 4, [9000.0] * 4, 4500.0, [4.0] * 3)
PLUG_Q3 = ([4.0] * 3, [4500.0] * 4, [9000.0] * 3 + [3500.0], 4500.0, [4.0] * 3)


class FakeClock:
    """A clock in seconds that moves only when told to (``advance``)."""

    def __init__(self):
        self.now_s = 100.0

    def __call__(self):
        return self.now_s

    def advance(self, seconds):
        self.now_s += seconds


class ScriptedFormulation:
    """Returns plans from a script: True = success, False = failure; rows encode the plan.

    With a ``clock``, each solve advances it by ``duration_s`` (a solve that "takes" that long).
    """

    def __init__(self, outcomes, horizon=6, clock=None, duration_s=0.0):
        self.outcomes = list(outcomes)
        self.horizon = horizon
        self.clock = clock
        self.duration_s = duration_s
        self.calls = 0
        self.resets = 0

    def reset(self):
        self.resets += 1

    def solve(self, data):
        ok = self.outcomes[self.calls]
        # Plan of call c: row j has the flows 1000*c + j (kg/min), easy to recognise.
        flows = np.array([[1000.0 * (self.calls + 1) + j] * 4 for j in range(self.horizon)])
        self.calls += 1
        if self.clock is not None:
            self.clock.advance(self.duration_s)
        levels = np.full((self.horizon + 1, 3), 4.0)
        return Plan(ok, 'ok' if ok else 'scripted failure', 7, 1.0, flows, levels)


def test_failures_follow_the_last_good_plan_and_are_counted():
    script = ScriptedFormulation([True, False, False, False, False, True, False])
    mpc = LineMpc(LineParams(), MpcSettings(horizon_steps=6, failures_until_failed=3),
                  formulation=script)
    first = mpc.step(*NOMINAL)
    assert first.success and not first.fallback_used and first.flows_kg_min == [1000.0] * 4
    expected_rows = [1001.0, 1002.0, 1003.0, 1004.0]
    expected_failed = [False, False, True, True]
    for i, (row, failed) in enumerate(zip(expected_rows, expected_failed), start=1):
        r = mpc.step(*NOMINAL)
        assert not r.success and r.fallback_used, r
        assert r.flows_kg_min == [row] * 4, f'failure {i}: not row {i} of the last good plan'
        assert r.consecutive_failures == mpc.consecutive_failures == i
        assert r.failed is failed and mpc.failed is failed, f'failure {i}'
        assert math.isnan(r.cost) and r.status == 'scripted failure'
    good = mpc.step(*NOMINAL)
    assert good.success and not good.failed and mpc.consecutive_failures == 0
    assert good.flows_kg_min == [6000.0] * 4
    again = mpc.step(*NOMINAL)
    assert again.flows_kg_min == [6001.0] * 4 and again.consecutive_failures == 1


def test_fallback_holds_the_last_row_and_clips_to_the_current_maxima():
    script = ScriptedFormulation([True] + [False] * 8, horizon=3)
    mpc = LineMpc(LineParams(), MpcSettings(horizon_steps=3, failures_until_failed=20),
                  formulation=script)
    mpc.step(*NOMINAL)
    rows = [mpc.step(*NOMINAL).flows_kg_min[0] for _ in range(4)]
    assert rows == [1001.0, 1002.0, 1002.0, 1002.0], 'after the plan: its last row'
    plugged = mpc.step(*PLUG_Q3)
    assert plugged.flows_kg_min == [1002.0, 1002.0, 1002.0, 1002.0]
    low = list(PLUG_Q3)
    low[2] = [9000.0, 500.0, 9000.0, 3500.0]
    assert mpc.step(*low).flows_kg_min == [1002.0, 500.0, 1002.0, 1002.0], \
        'a fallback move is clipped to the flow maxima of the sample'


def test_without_a_good_plan_the_previous_flows_are_held():
    script = ScriptedFormulation([False, False])
    mpc = LineMpc(LineParams(), MpcSettings(horizon_steps=6), formulation=script)
    r = mpc.step([4.0] * 3, [4500.0, 4400.0, 4300.0, 4200.0], [9000.0] * 3 + [3500.0],
                 4500.0, [4.0] * 3)
    assert r.fallback_used and r.planned_flows_kg_min is None
    assert r.flows_kg_min == [4500.0, 4400.0, 4300.0, 3500.0]


def test_a_solve_over_its_time_budget_counts_as_failed():
    # Solves that succeed but take 50 ms on the MPC's clock, against a 10 ms budget.
    clock = FakeClock()
    script = ScriptedFormulation([True, True, True], clock=clock, duration_s=0.05)
    mpc = LineMpc(LineParams(), MpcSettings(horizon_steps=6, time_budget_s=0.01,
                                            failures_until_failed=2), formulation=script,
                  clock=clock)
    results = [mpc.step(*NOMINAL) for _ in range(3)]
    assert all(not r.success and r.fallback_used for r in results)
    assert 'over time budget 0.050 s > 0.010 s' in results[0].status, results[0].status
    for r in results:
        assert_allclose(r.solve_time_s, 0.05, rtol=1e-12, atol=0,
                        err_msg='solve time is not the difference of two clock readings')
    assert [r.failed for r in results] == [False, True, True]


def test_a_solve_within_its_time_budget_is_used():
    clock = FakeClock()
    script = ScriptedFormulation([True], clock=clock, duration_s=0.009)
    mpc = LineMpc(LineParams(), MpcSettings(horizon_steps=6, time_budget_s=0.01),
                  formulation=script, clock=clock)
    r = mpc.step(*NOMINAL)
    assert r.success and not r.fallback_used and r.status == 'ok', r.status


def test_reset_forgets_plan_and_count():
    script = ScriptedFormulation([True, False, False])
    mpc = LineMpc(LineParams(), MpcSettings(horizon_steps=6), formulation=script)
    mpc.step(*NOMINAL)
    mpc.step(*NOMINAL)
    mpc.reset()
    assert script.resets == 2 and mpc.consecutive_failures == 0
    r = mpc.step([4.0] * 3, [4321.0] * 4, [9000.0] * 4, 4500.0, [4.0] * 3)
    assert r.flows_kg_min == [4321.0] * 4, 'after reset there is no last good plan'


def test_ipopt_with_one_iteration_fails_and_holds_the_flows():
    mpc = LineMpc(LineParams(), MpcSettings(formulation='ipopt', max_iterations=1,
                                            failures_until_failed=2))
    results = [mpc.step(*PLUG_Q3) for _ in range(3)]
    for i, r in enumerate(results, start=1):
        assert not r.success and r.fallback_used
        assert r.status == 'Maximum_Iterations_Exceeded'
        assert r.consecutive_failures == i
        assert_allclose(r.flows_kg_min, [4500.0, 4500.0, 4500.0, 3500.0], rtol=0, atol=0,
                        err_msg='no good plan yet: previous flows, clipped to the plug')
    assert [r.failed for r in results] == [False, True, True]


def test_qp_with_a_tiny_time_budget_fails_every_sample():
    mpc = LineMpc(LineParams(), MpcSettings(time_budget_s=1e-6, failures_until_failed=3))
    results = [mpc.step(*NOMINAL) for _ in range(3)]
    assert all('over time budget' in r.status for r in results)
    assert [r.consecutive_failures for r in results] == [1, 2, 3]
    assert results[-1].failed


def test_qp_iteration_limit_falls_back_to_the_last_good_plan_after_a_plug():
    # hpipm needs 1 iteration at the nominal point and 6-9 after the q3 plug: with a limit
    # of 4 the solves before the plug succeed and those after it fail.
    params = LineParams()
    mpc = LineMpc(params, MpcSettings(max_iterations=4, failures_until_failed=3))
    run = run_mpc(mpc, 10.5, changes=[(3, 3500.0, 10.0)])
    plug = 60
    assert all(r.success for r in run.results[:plug])
    after = run.results[plug:]
    assert all(not r.success and r.fallback_used for r in after)
    assert [r.consecutive_failures for r in after] == [1, 2, 3]
    assert [r.failed for r in after] == [False, False, True]
    good_plan = run.results[plug - 1].planned_flows_kg_min
    for i, r in enumerate(after, start=1):
        expected = np.minimum(good_plan[i], [9000.0, 9000.0, 9000.0, 3500.0])
        assert_allclose(r.flows_kg_min, expected, rtol=0, atol=0,
                        err_msg=f'failure {i}: not the next move of the last good plan')


class LoadedMachineClock(FakeClock):
    """A wall clock on a machine so loaded that every solve takes ``solve_s`` (each reading
    is ``solve_s`` after the previous one: a solve spans two readings)."""

    def __init__(self, solve_s):
        super().__init__()
        self.solve_s = solve_s

    def __call__(self):
        self.advance(self.solve_s)
        return self.now_s


def test_in_virtual_time_a_slow_solve_is_judged_by_its_status_alone():
    clock = FakeClock()
    script = ScriptedFormulation([True, True], clock=clock, duration_s=0.05)
    mpc = LineMpc(LineParams(), MpcSettings(horizon_steps=6, time_budget_s=0.01),
                  formulation=script, clock=clock, real_time=False)
    r = mpc.step(*NOMINAL)
    assert r.success and not r.fallback_used and r.status == 'ok', r.status
    mpc.real_time = True
    r = mpc.step(*NOMINAL)
    assert not r.success and 'over time budget' in r.status, r.status


def test_the_simulators_mpc_control_does_not_depend_on_the_machines_load():
    # A clean-clone CI run failed test_mpc_steady_state on 'a solve failed': the simulator
    # rejected solves over the 2 s budget on a loaded machine (solves take ~3 ms here). The
    # same closed loop on a clock where every solve takes 5 s gives the same control.
    changes = [(3, 3500.0, 10.0)]
    loaded = LineMpc(LineParams(), MpcSettings(), clock=LoadedMachineClock(5.0))
    assert loaded.real_time, 'a LineMpc of its own is in real time'
    slow = run_mpc(loaded, 20.0, changes=changes)
    fast = run_mpc(LineMpc(LineParams(), MpcSettings()), 20.0, changes=changes)
    assert all(r.success for r in slow.results), 'the simulator rejected a slow solve'
    assert_allclose(slow.flows_kg_min, fast.flows_kg_min, rtol=0, atol=1e-9,
                    err_msg='the control depends on the wall time of the solves')
    assert_allclose(slow.final_levels_m, fast.final_levels_m, rtol=0, atol=1e-12)


def test_ipopt_has_a_wall_time_limit_in_real_time_only():
    settings = MpcSettings(formulation='ipopt', time_budget_s=2.0)
    mpc = LineMpc(LineParams(), settings, real_time=False)
    assert mpc.formulation.settings.time_budget_s == math.inf
    first = mpc.step(*PLUG_Q3)
    warm = mpc.formulation.warm_start
    mpc.real_time = True
    assert mpc.formulation.settings.time_budget_s == 2.0, 'not rebuilt with the limit'
    for kept, before in zip(mpc.formulation.warm_start, warm, strict=True):
        assert_allclose(kept, before, rtol=0, atol=0, err_msg='the rebuild lost the warm start')
    assert first.success and mpc.step(*PLUG_Q3).success
    mpc.retune(time_budget_s=3.0)
    assert mpc.formulation.settings.time_budget_s == 3.0, 'a retuned budget is not its limit'
    mpc.real_time = False
    mpc.retune(time_budget_s=4.0)
    assert mpc.formulation.settings.time_budget_s == math.inf, 'a limit in virtual time'
    assert mpc.settings.time_budget_s == 4.0 and mpc.step(*PLUG_Q3).success
