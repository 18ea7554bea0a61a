"""Closed loop of the line MPC with the plant model, in process (for tests and benchmarks).

The plant is :class:`tank_plant.model.TankLine` (the one model); each sample the MPC sees the
plant's levels, the flows the plant delivered in the previous sample and the current flow
maxima, and its flows are applied for one sample (the plant clips them to the maxima).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional, Sequence, Tuple

import numpy as np

from tank_plant.model import LineParams, TankLine

from .controller import LineMpc, MpcResult

#: A plug (or its clearing): (flow index i of q_i, new maximum [kg/min], time [min]).
FlowMaximumChange = Tuple[int, float, float]


@dataclass
class ClosedLoopRun:
    """Samples of a closed-loop run; row k is the sample starting at ``t_min[k]``."""

    t_min: np.ndarray
    """Start time of each sample [min]."""
    levels_m: np.ndarray
    """Levels measured at the start of each sample (K x n) [m]."""
    flows_kg_min: np.ndarray
    """Flows the MPC asked for in each sample (K x (n+1)) [kg/min]."""
    applied_kg_min: np.ndarray
    """Flows the plant delivered in each sample (mean over the sample) [kg/min]."""
    final_levels_m: np.ndarray
    """Levels at the end of the last sample [m]."""
    results: List[MpcResult] = field(repr=False, default_factory=list)
    overflow_kg: float = 0.0
    inflow_kg: float = 0.0
    outflow_kg: float = 0.0

    @property
    def solve_times_s(self) -> np.ndarray:
        return np.array([r.solve_time_s for r in self.results])


def simulate(mpc: LineMpc, minutes: float, *,
             changes: Sequence[FlowMaximumChange] = (),
             levels_m: Optional[Sequence[float]] = None,
             flows_kg_min: Optional[Sequence[float]] = None,
             tpm_setpoint_kg_min: Optional[float] = None,
             level_setpoints_m: Optional[Sequence[float]] = None,
             flow_maxima_kg_min: Optional[Sequence[float]] = None,
             t0_min: float = 0.0) -> ClosedLoopRun:
    """Run ``minutes`` of closed loop from ``t0_min`` (nominal state unless given).

    ``changes`` are flow-maximum changes applied at the start of the sample at their time.
    ``flow_maxima_kg_min`` sets the maxima at the start (e.g. a plug already in place).
    """
    params: LineParams = mpc.params
    dt = mpc.settings.dt_min
    plant = TankLine(params, levels_m, t_min=t0_min)
    if flow_maxima_kg_min is not None:
        for i, value in enumerate(flow_maxima_kg_min):
            plant.set_flow_maximum(i, value)
    prev = list(flows_kg_min) if flows_kg_min is not None else params.nominal_flows()
    tpm = params.q_nominal_kg_min if tpm_setpoint_kg_min is None else tpm_setpoint_kg_min
    h_s = params.nominal_levels() if level_setpoints_m is None else list(level_setpoints_m)
    n_samples = int(round(minutes / dt))
    pending = sorted(changes, key=lambda c: c[2])
    t, levels, flows, applied, results = [], [], [], [], []
    inflow = outflow = 0.0
    for k in range(n_samples):
        now = t0_min + k * dt
        while pending and pending[0][2] <= now + 1e-9:
            index, value, _ = pending.pop(0)
            plant.set_flow_maximum(index, value)
        t.append(now)
        levels.append(list(plant.levels_m))
        result = mpc.step(plant.levels_m, prev, plant.flow_maxima_kg_min, tpm, h_s)
        step = plant.step(result.flows_kg_min, dt)
        prev = step.applied_flows_kg_min
        inflow += prev[0] * dt
        outflow += prev[-1] * dt
        flows.append(result.flows_kg_min)
        applied.append(prev)
        results.append(result)
    return ClosedLoopRun(np.array(t), np.array(levels), np.array(flows), np.array(applied),
                         np.array(plant.levels_m), results,
                         overflow_kg=float(sum(plant.total_overflow_kg)),
                         inflow_kg=inflow, outflow_kg=outflow)
