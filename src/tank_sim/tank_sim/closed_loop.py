"""The in-process closed loop: plant, control structure and scenario in one process.

One sample ``k`` at ``t_k = k dt``, exactly as the distributed system does it over topics:

1. the scenario's events due at ``t_k`` change the conditions (plugs reach the plant and the
   controllers at the same sample: the report's plug is known, it sets the manual setpoint);
2. the active structure computes the flow setpoints from the levels ``h(t_k)``, the
   conditions and the flows delivered over the previous interval;
3. the plant integrates over ``[t_k, t_k + dt)`` and reports the delivered flows and events.
"""
from __future__ import annotations

from typing import Dict, List, Optional, Sequence

from tank_plant.model import LineParams, TankLine
from tank_plant.scenario import Conditions, Scenario, ScenarioPlayer
from tank_src_controllers.structures import SRC_STRUCTURES, SrcLine

from tank_sim.record import RunRecord

MPC = 'mpc'
STRUCTURES = SRC_STRUCTURES + (MPC,)
DEFAULT_DT_MIN = 10.0 / 60.0
DEFAULT_DURATION_MIN = 300.0


def check_structure(name: str) -> str:
    if name not in STRUCTURES:
        raise ValueError(f"unknown structure '{name}', expected one of {', '.join(STRUCTURES)}")
    return name


def check_scenario_structures(scenario: Scenario) -> None:
    """Refuse a scenario whose structure events name an unknown structure."""
    for event in scenario.events:
        if event.kind == 'structure':
            try:
                check_structure(event.value)
            except ValueError as exc:
                raise ValueError(f'{scenario.source}: event at {event.t_min:g} min: {exc}') \
                    from None


class LineControl:
    """The control of the whole line: SRC stations and, when asked for, the MPC.

    Switching between SRC structures is bumpless (stations seed the new law from the applied
    flows); switching to or from the MPC starts the new controller from the applied flows.
    """

    def __init__(self, params: LineParams, structure: str, dt_min: float,
                 initial_flows: Sequence[float], mpc_settings=None,
                 fallback_structure: str = 'src_tracking'):
        self.params = params
        self.dt_min = dt_min
        self.active = check_structure(structure)
        self.src = SrcLine(params, structure if structure != MPC else SRC_STRUCTURES[-1],
                           initial_flows)
        self._mpc_settings = mpc_settings
        self._reseed_src = False
        self.fallback = fallback_structure
        self._pending_fallback = False
        self.mpc = None
        self.last_mpc_result = None

    def switch(self, structure: str) -> None:
        check_structure(structure)
        if structure == MPC and self.active != MPC and self.mpc is not None:
            self.mpc.reset()  # a plan from before another structure ran is stale
        if structure != MPC:
            # Back from the MPC: the stations start from the flows of this sample's step.
            self._reseed_src = self._reseed_src or self.active == MPC
            self.src.switch(structure)
        self.active = structure

    def _mpc(self):
        if self.mpc is None:
            from tank_mpc.controller import LineMpc  # casadi only when needed
            from tank_mpc.settings import MpcSettings
            settings = self._mpc_settings or MpcSettings()
            self.mpc = LineMpc(self.params, settings)
        return self.mpc

    def step(self, levels: Sequence[float], conditions: Conditions,
             applied_flows: Sequence[float]) -> List[float]:
        if self._pending_fallback:
            # The MPC reported itself failed last sample: the supervisor's fallback.
            self._pending_fallback = False
            self.switch(self.fallback)
        if self.active == MPC:
            result = self._mpc().step(levels, applied_flows, conditions.flow_maxima,
                                      conditions.tpm_setpoint, conditions.level_setpoints)
            self.last_mpc_result = result
            self._pending_fallback = result.failed
            return list(result.flows_kg_min)
        if self._reseed_src:
            self.src.reseed(applied_flows)
            self._reseed_src = False
        return self.src.step(levels, conditions.level_setpoints, conditions.flow_maxima,
                             conditions.tpm_setpoint, applied_flows, self.dt_min)


def simulate(params: LineParams, structure: str, scenario: Scenario,
             duration_min: float = DEFAULT_DURATION_MIN, dt_min: float = DEFAULT_DT_MIN,
             initial_levels: Optional[Sequence[float]] = None,
             initial_flows: Optional[Sequence[float]] = None, mpc_settings=None) -> RunRecord:
    """Run ``structure`` on ``scenario`` for ``duration_min`` minutes and record it."""
    check_scenario_structures(scenario)
    plant = TankLine(params, initial_levels)
    applied = list(initial_flows) if initial_flows is not None else params.nominal_flows()
    control = LineControl(params, structure, dt_min, applied, mpc_settings)
    conditions = Conditions.nominal(params, structure)
    player = ScenarioPlayer(scenario)
    record = RunRecord(structure, scenario.name, params.n_tanks, dt_min)
    steps = int(round(duration_min / dt_min))
    diagnostics: Dict[str, List[float]] = {}
    for k in range(steps):
        t = k * dt_min
        conditions, fired = player.advance(conditions, t)
        for event in fired:
            if event.kind == 'flow_max':
                plant.set_flow_maximum(event.target, event.value)
            elif event.kind == 'structure':
                control.switch(event.value)
        levels = plant.levels_m
        setpoints = control.step(levels, conditions, applied)
        result = plant.step(setpoints, dt_min)
        applied = result.applied_flows_kg_min
        record.append(t, levels, applied, plant.flow_maxima_kg_min, conditions.tpm_setpoint,
                      conditions.level_setpoints)
        for event in result.events:
            record.events.append({'t_min': event.t_min, 'tank': event.tank, 'kind': event.kind})
        if control.last_mpc_result is not None and control.active == MPC:
            diagnostics.setdefault('mpc_solve_time_s', []).append(
                control.last_mpc_result.solve_time_s)
    record.final_levels = list(plant.levels_m)
    record.diagnostics = diagnostics
    return record
