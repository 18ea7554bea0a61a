"""The line MPC: one interface over both formulations, with the failure policy.

:class:`LineMpc` takes the measurements of one sample and returns the flows q_0..q_N to apply
(:class:`MpcResult`). It builds its formulation once (tank_mpc.formulation for 'ipopt',
tank_mpc.qp for 'qp', see :class:`tank_mpc.settings.MpcSettings`), and the formulation warm
starts each sample from its previous solution shifted by one sample.

Failure policy (pure, no ROS): a solve that fails (solver status not successful, e.g. the
iteration limit) or takes longer than ``settings.time_budget_s`` is not used. Instead the
controller applies the next move of the last good plan: ``i`` samples after the last good
solve, row ``i`` of its planned flows (the last row once the plan is used up), clipped to the
current bounds ``0..maximum``. Before any good solve it holds the previous flows (clipped).
Consecutive failures are counted in ``consecutive_failures``; once
``settings.failures_until_failed`` are reached in a row the result reports ``failed`` (the
caller should switch to another control structure); a good solve resets the count.

:class:`LineMpc` regulates from the state it is given. The offset-free MPC
(tank_mpc.offset_free) gives it estimated levels, disturbances and flow bounds instead of
the measured levels and the conditions' maxima.

Time budget and virtual time: the budget is a real-time deadline. Where time is virtual, in
lockstep and in the in-process simulator, the line waits for the answer however long the
solve takes, as it waits for every node (tank_msgs_py.pace: every deadline is 0 in lockstep).
There a solve is judged by its solver status alone, so a run's control does not depend on
how loaded the machine is: :attr:`LineMpc.real_time` False (the simulator sets it, and the
MPC node follows the line's pace). IPOPT's own wall-time limit follows it too.

Retuning (:meth:`LineMpc.retune`): new cost weights, time budget or failure count take
effect at the next solve. New weights rebuild the formulation (the weights are in its
Hessian), and so does IPOPT's new time budget in real time (its wall-time limit is an
option of the solver). A rebuild keeps the warm start, so the next solve starts from the
shifted previous plan, and the last good plan and the failure count are kept as they are.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
import math
import time
from typing import Callable, List, Optional, Sequence

import numpy as np

from tank_plant.model import LineParams

from .estimator import Estimate
from .formulation import CollocationMpc
from .problem import Plan, ProblemData, flow_setpoint
from .qp import StructuredQpMpc
from .settings import MpcSettings


@dataclass
class MpcResult:
    """What one call of :meth:`LineMpc.step` decided (flows in kg/min, levels in m)."""

    flows_kg_min: List[float]
    """Flow setpoints q_0..q_N to apply now."""
    success: bool
    """This sample's solve succeeded (in real time: within its time budget) and its plan was
    used."""
    status: str
    """Solver status, with '(over time budget ...)' appended when the budget was exceeded in
    real time."""
    iterations: int
    """Solver iterations of this sample's solve (-1 where the plugin does not report them:
    piqp, osqp)."""
    solve_time_s: float
    """Time of this sample's solve [s], read on the MPC's clock (wall clock by default)."""
    cost: float
    """Objective of this sample's plan (eq. 32 + slack penalty); nan when not successful."""
    fallback_used: bool
    """The flows come from the last good plan (or the held previous flows), not this solve."""
    failed: bool = False
    """``consecutive_failures`` reached ``settings.failures_until_failed``."""
    consecutive_failures: int = 0
    """Failed solves in a row, this one included."""
    flow_setpoint_kg_min: float = math.nan
    """u_s used in the cost: the lowest of the TPM setpoint and the flows' maxima (with a
    disturbance: the throughput of the flow targets, tank_mpc.problem)."""
    flow_bounds_kg_min: Optional[List[float]] = None
    """Upper bound of each flow in this sample's problem [kg/min]."""
    estimate: Optional[Estimate] = field(default=None, repr=False)
    """The estimator's state after this sample's measurement (offset-free MPC only)."""
    planned_flows_kg_min: Optional[np.ndarray] = field(default=None, repr=False)
    """N x (n+1) plan the flows were taken from (None when holding the previous flows)."""
    planned_levels_m: Optional[np.ndarray] = field(default=None, repr=False)
    """(N+1) x n predicted levels of that plan."""


class LineMpc:
    """MPC of ``params.n_tanks`` tanks in series (report section 3.5), one call per sample."""

    def __init__(self, params: LineParams, settings: Optional[MpcSettings] = None, *,
                 formulation=None, clock: Callable[[], float] = time.perf_counter,
                 real_time: bool = True):
        """Build the formulation chosen by ``settings`` once (build times: docs/mpc_benchmark.md).

        ``formulation`` replaces it with any object with ``solve(ProblemData) -> Plan`` and
        ``reset()`` (used by the tests of the failure policy). ``clock`` returns a time in
        seconds; the solve time checked against ``settings.time_budget_s`` is the difference
        of two readings (tests pass a fake clock instead of waiting). ``real_time``: whether
        the time budget applies (module docstring; :attr:`real_time`).
        """
        self.params = params
        self.clock = clock
        self.settings = settings if settings is not None else MpcSettings()
        self.settings.weights(params.n_tanks)   # validates the weight sizes
        self._real_time = bool(real_time)
        self.formulation = formulation if formulation is not None else self._build(self.settings)
        self.reset()

    def _built_with(self, settings: MpcSettings) -> MpcSettings:
        """The settings the formulation is built with: no wall-time limit in virtual time."""
        return settings if self._real_time else replace(settings, time_budget_s=math.inf)

    def _build(self, settings: MpcSettings):
        built = self._built_with(settings)
        if built.formulation == 'ipopt':
            return CollocationMpc(self.params, built)
        return StructuredQpMpc(self.params, built)

    def _rebuild(self, settings: MpcSettings) -> None:
        """Build the formulation for ``settings`` again, keeping the warm start."""
        formulation = self._build(settings)
        formulation.warm_start = self.formulation.warm_start
        self.formulation = formulation

    def _needs_rebuild(self, built: MpcSettings, wanted: MpcSettings) -> bool:
        """Whether a formulation built with ``built`` cannot serve ``wanted`` (both as
        :meth:`_built_with` gives them): the weights are in the Hessian, and IPOPT's
        wall-time limit is one of its options."""
        if any(getattr(built, w) != getattr(wanted, w) for w in self._WEIGHTS):
            return True
        return wanted.formulation == 'ipopt' and built.time_budget_s != wanted.time_budget_s

    @property
    def real_time(self) -> bool:
        """The time budget applies (True) or time is virtual (False: module docstring)."""
        return self._real_time

    @real_time.setter
    def real_time(self, value: bool) -> None:
        built = self._built_with(self.settings)
        self._real_time = bool(value)
        if self._needs_rebuild(built, self._built_with(self.settings)):
            self._rebuild(self.settings)

    #: Settings :meth:`retune` may change while the controller runs.
    RETUNABLE = ('level_weight', 'flow_weight', 'move_weight', 'time_budget_s',
                 'failures_until_failed')
    _WEIGHTS = ('level_weight', 'flow_weight', 'move_weight')

    def retune(self, **changes) -> None:
        """Change :data:`RETUNABLE` settings from the next solve on (module docstring).

        :raises ValueError: for another setting or a value the settings refuse; nothing
            changes then.
        """
        unknown = set(changes) - set(self.RETUNABLE)
        if unknown:
            raise ValueError(f'cannot retune {sorted(unknown)} (only {", ".join(self.RETUNABLE)})')
        settings = replace(self.settings, **changes)   # validates (MpcSettings.__post_init__)
        settings.weights(self.params.n_tanks)
        if self._needs_rebuild(self._built_with(self.settings), self._built_with(settings)):
            self._rebuild(settings)
        self.settings = settings

    def reset(self) -> None:
        """Forget the warm start, the last good plan and the failure count."""
        self.formulation.reset()
        self._good: Optional[Plan] = None
        self._since_good = 0
        self.consecutive_failures = 0
        self.last_result: Optional[MpcResult] = None

    def state(self) -> dict:
        """A checkpoint: the warm start, the last good plan and the failure count (JSON)."""
        def listed(arrays):
            return None if arrays is None else [None if a is None else np.asarray(a).tolist()
                                                for a in arrays]
        good = self._good
        return {'warm_start': listed(self.formulation.warm_start),
                'good': None if good is None else {
                    'status': good.status, 'iterations': good.iterations, 'cost': good.cost,
                    'flows_kg_min': good.flows_kg_min.tolist(),
                    'levels_m': good.levels_m.tolist(),
                    'slacks_m': None if good.slacks_m is None else good.slacks_m.tolist()},
                'since_good': self._since_good,
                'consecutive_failures': self.consecutive_failures}

    def restore(self, state: dict) -> None:
        """Continue from :meth:`state` of an MPC with the same settings (resume warm)."""
        self.formulation.warm_start = state['warm_start']
        g = state['good']
        self._good = None if g is None else Plan(
            True, g['status'], int(g['iterations']), float(g['cost']),
            np.array(g['flows_kg_min']), np.array(g['levels_m']),
            None if g['slacks_m'] is None else np.array(g['slacks_m']))
        self._since_good = int(state['since_good'])
        self.consecutive_failures = int(state['consecutive_failures'])

    @property
    def failed(self) -> bool:
        """The configured number of consecutive failures has been reached."""
        return self.consecutive_failures >= self.settings.failures_until_failed

    def _vector(self, name: str, values: Sequence[float], size: int) -> np.ndarray:
        try:
            a = np.asarray(values, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f'{name} must be numbers: {exc}') from None
        if a.shape != (size,):
            raise ValueError(f'{name} needs {size} values, got shape {a.shape}')
        if not np.all(np.isfinite(a)):
            raise ValueError(f'{name} must be finite, got {a.tolist()}')
        return a

    def problem_data(self, levels_m, prev_flows_kg_min, flow_maxima_kg_min,
                     tpm_setpoint_kg_min, level_setpoints_m,
                     disturbance_kg_min=None) -> ProblemData:
        """Check the inputs of :meth:`step` and assemble one sample's problem data."""
        p = self.params
        n, m = p.n_tanks, p.n_flows
        h0 = self._vector('levels_m', levels_m, n)
        q_prev = self._vector('prev_flows_kg_min', prev_flows_kg_min, m)
        q_max = self._vector('flow_maxima_kg_min', flow_maxima_kg_min, m)
        h_s = self._vector('level_setpoints_m', level_setpoints_m, n)
        tpm = self._vector('tpm_setpoint_kg_min', [tpm_setpoint_kg_min], 1)[0]
        d = (None if disturbance_kg_min is None
             else self._vector('disturbance_kg_min', disturbance_kg_min, n))
        if np.any(q_max < p.q_min_kg_min) or np.any(q_max > p.q_max_kg_min):
            raise ValueError(f'flow_maxima_kg_min must lie in {p.q_min_kg_min}..'
                             f'{p.q_max_kg_min} kg/min, got {q_max.tolist()}')
        if not p.q_min_kg_min <= tpm <= p.q_max_kg_min:
            raise ValueError(f'tpm_setpoint_kg_min must lie in {p.q_min_kg_min}..'
                             f'{p.q_max_kg_min} kg/min, got {tpm}')
        return ProblemData(levels_m=h0, prev_flows_kg_min=q_prev, flow_upper_kg_min=q_max,
                           flow_setpoint_kg_min=flow_setpoint(q_max, tpm, d),
                           level_setpoints_m=h_s, disturbance_kg_min=d)

    def step(self, levels_m: Sequence[float], prev_flows_kg_min: Sequence[float],
             flow_maxima_kg_min: Sequence[float], tpm_setpoint_kg_min: float,
             level_setpoints_m: Sequence[float],
             disturbance_kg_min: Optional[Sequence[float]] = None) -> MpcResult:
        """Solve one sample and return the flows q_0..q_N to apply [kg/min].

        ``levels_m``: measured levels (n); ``prev_flows_kg_min``: flows applied in the
        previous sample (n+1), the reference of the first move; ``flow_maxima_kg_min``: each
        flow's maximum (n+1, plugs included), which bounds it over the horizon;
        ``tpm_setpoint_kg_min``: the throughput setpoint; it enters the cost through
        u_s = min(TPM setpoint, flow maxima) and bounds nothing: q_0 is bounded by its maximum
        only (decided against the reference numbers, see tank_mpc.problem);
        ``level_setpoints_m``: h_s (n); ``disturbance_kg_min``: the unmeasured outflow out of
        each tank (n) the prediction and the flow targets allow for (None: none, the
        report's problem; tank_mpc.problem). Raises ValueError on wrong shapes or values.
        """
        data = self.problem_data(levels_m, prev_flows_kg_min, flow_maxima_kg_min,
                                 tpm_setpoint_kg_min, level_setpoints_m, disturbance_kg_min)
        budget = self.settings.time_budget_s
        start = self.clock()
        try:
            plan = self.formulation.solve(data)
        except RuntimeError as exc:   # CasADi raises RuntimeError on evaluation errors
            plan = Plan(False, f'exception: {exc}', -1, math.nan,
                        np.zeros((0, self.params.n_flows)), np.zeros((0, self.params.n_tanks)))
        elapsed = self.clock() - start
        status = plan.status
        ok = plan.success
        if ok and self._real_time and elapsed > budget:
            ok = False
            status = f'{status} (over time budget {elapsed:.3f} s > {budget:.3f} s)'
        if ok:
            self._good = plan
            self._since_good = 0
            self.consecutive_failures = 0
            flows = plan.flows_kg_min[0]
            source = plan
        else:
            self.consecutive_failures += 1
            self._since_good += 1
            if self._good is not None:
                rows = self._good.flows_kg_min
                flows = rows[min(self._since_good, rows.shape[0] - 1)]
                source = self._good
            else:
                flows = data.prev_flows_kg_min
                source = None
        flows = np.clip(flows, self.params.q_min_kg_min, data.flow_upper_kg_min)
        result = MpcResult(
            flows_kg_min=[float(q) for q in flows], success=ok, status=status,
            iterations=int(plan.iterations), solve_time_s=elapsed,
            cost=float(plan.cost) if ok else math.nan, fallback_used=not ok,
            failed=self.failed, consecutive_failures=self.consecutive_failures,
            flow_setpoint_kg_min=data.flow_setpoint_kg_min,
            flow_bounds_kg_min=[float(q) for q in data.flow_upper_kg_min],
            planned_flows_kg_min=None if source is None else source.flows_kg_min,
            planned_levels_m=None if source is None else source.levels_m)
        self.last_result = result
        return result
