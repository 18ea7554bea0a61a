"""MPC closed loops for the MPC tests, by the one in-process loop (tank_sim.closed_loop).

:func:`run_mpc` turns the tests' plug lists into a scenario and returns the record as numpy
arrays under the names the tests use. The MPC runs alone (no supervisor fallback), so a test
of the failure policy sees every result of the MPC.
"""
from dataclasses import dataclass, field
from typing import List, Optional, Sequence, Tuple

import numpy as np

from tank_plant.scenario import Event, FLOW_MAX, Scenario, TPM_SETPOINT
from tank_sim.closed_loop import simulate

#: A plug (or its clearing): (flow index i of q_i, new maximum [kg/min], time [min]).
FlowMaximumChange = Tuple[int, float, float]


@dataclass
class MpcRun:
    """Row k is the sample starting at ``t_min[k]``."""

    t_min: np.ndarray           # start of each sample [min]
    levels_m: np.ndarray        # levels at the start of each sample (K x n) [m]
    flows_kg_min: np.ndarray    # flows the MPC asked for (K x (n+1)) [kg/min]
    applied_kg_min: np.ndarray  # flows the plant delivered (mean over the sample) [kg/min]
    final_levels_m: np.ndarray  # levels at the end of the last sample [m]
    results: List = field(repr=False, default_factory=list)
    overflow_kg: float = 0.0
    inflow_kg: float = 0.0
    outflow_kg: float = 0.0


def run_mpc(mpc, minutes: float, *, changes: Sequence[FlowMaximumChange] = (),
            levels_m: Optional[Sequence[float]] = None,
            tpm_setpoint_kg_min: Optional[float] = None,
            flow_maxima_kg_min: Optional[Sequence[float]] = None,
            t0_min: float = 0.0) -> MpcRun:
    """``minutes`` of closed loop from ``t0_min``: maxima and TPM at the start, then changes."""
    params = mpc.params
    events = []
    for j, q_max in enumerate(flow_maxima_kg_min or ()):
        if q_max != params.q_max_kg_min:
            events.append(Event(0.0, FLOW_MAX, j, float(q_max)))
    if tpm_setpoint_kg_min is not None:
        events.append(Event(0.0, TPM_SETPOINT, None, float(tpm_setpoint_kg_min)))
    events += [Event(t - t0_min, FLOW_MAX, j, float(v)) for j, v, t in changes]
    scenario = Scenario('mpc test', tuple(sorted(events, key=lambda e: e.t_min)))
    dt = mpc.settings.dt_min
    record = simulate(params, 'mpc', scenario, minutes, dt, initial_levels=levels_m, mpc=mpc,
                      fallback_structure=None)
    applied = np.array(record.flows)
    return MpcRun(np.array(record.t_min) + t0_min, np.array(record.levels),
                  np.array(record.setpoints), applied, np.array(record.final_levels),
                  record.mpc_results, overflow_kg=float(sum(record.overflow_kg)),
                  inflow_kg=float(applied[:, 0].sum() * dt),
                  outflow_kg=float(applied[:, -1].sum() * dt))
