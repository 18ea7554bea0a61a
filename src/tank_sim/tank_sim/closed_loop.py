"""The in-process closed loop: plant, control structure and scenario in one process.

One sample ``k`` at ``t_k = k dt``, exactly as the distributed system does it over topics:

1. the scenario's events due at ``t_k`` change the conditions and the disturbances: a
   measured plug reaches the plant and the controllers at the same sample (the report's
   plug is known, it sets the manual setpoint); an unmeasured plug and a leak reach the
   plant alone (tank_plant.scenario.Disturbances); the supervisor's MPC fallback, if the MPC
   reported itself failed, changes the structure;
2. the controllers answer sample ``k`` from the *measured* levels (the true ones with the
   scenario's sensor noise, tank_plant.model.LevelNoise), the applied flows and the
   conditions, with the line as they model it (LineParams.model_line: the model area),
   through the same protocol objects the nodes use
   (tank_src_controllers.protocol.SrcLine for the stations, tank_mpc.protocol.MpcProtocol
   for the MPC): the conditions' structure says which one drives;
3. the plant integrates over ``[t_k, t_k + dt)`` and reports the delivered flows and events.

Every structure runs here, the MPC included; :func:`simulate` returns a
:class:`~tank_sim.record.RunRecord` with, besides the time series, the setpoints asked for
and (for the MPC) every sample's :class:`~tank_mpc.controller.MpcResult`.
"""
from __future__ import annotations

from typing import Callable, Optional, Sequence

from tank_msgs_py.contract import DEFAULT_FALLBACK, Structure
from tank_plant.model import LevelNoise, LineParams, TankLine
from tank_plant.scenario import (Conditions, Disturbances, Event, Scenario, ScenarioPlayer,
                                 STRUCTURE)
from tank_src_controllers.protocol import SrcLine

from tank_sim.record import RunRecord

DEFAULT_DT_MIN = 10.0 / 60.0
DEFAULT_DURATION_MIN = 300.0


class LineControl:
    """The control of the whole line: the SRC stations and, when asked for, the MPC.

    Which one drives at a sample is the structure of that sample's conditions, as on the
    topics. Switching between SRC structures is bumpless (stations seed the new law from the
    applied flows); the MPC starts from a reset controller, and stations coming back from it
    start from the applied flows.
    """

    def __init__(self, params: LineParams, dt_min: float, mpc=None, mpc_settings=None):
        self.params = params
        self.dt_s = dt_min * 60.0
        self.src = SrcLine(params, self.dt_s)
        self._mpc = mpc
        self._mpc_settings = mpc_settings
        self._mpc_protocol = None

    @property
    def mpc_protocol(self):
        if self._mpc_protocol is None:
            from tank_mpc.controller import LineMpc  # casadi only when needed
            from tank_mpc.protocol import MpcProtocol
            from tank_mpc.settings import MpcSettings
            mpc = self._mpc or LineMpc(self.params, self._mpc_settings or MpcSettings())
            self._mpc_protocol = MpcProtocol(mpc, self.dt_s)
        return self._mpc_protocol

    def step(self, t_s: float, levels: Sequence[float], conditions: Conditions,
             applied_flows: Sequence[float]):
        """(setpoints q_0..q_N, MpcResult or None) for sample ``t_s``."""
        if Structure(conditions.structure) is not Structure.MPC:
            return self.src.step(t_s, levels, conditions, applied_flows), None
        mpc = self.mpc_protocol
        mpc.add_levels(t_s, levels)
        mpc.add_applied(t_s, applied_flows)
        mpc.add_conditions(t_s, conditions)
        reply = mpc.poll()
        return list(reply.result.flows_kg_min), reply.result


def simulate(params: LineParams, structure: str, scenario: Scenario,
             duration_min: float = DEFAULT_DURATION_MIN, dt_min: float = DEFAULT_DT_MIN,
             initial_levels: Optional[Sequence[float]] = None,
             initial_flows: Optional[Sequence[float]] = None, mpc_settings=None, mpc=None,
             fallback_structure: Optional[str] = DEFAULT_FALLBACK,
             before_sample: Optional[Callable[[int, 'LineControl'], None]] = None) -> RunRecord:
    """Run ``structure`` on ``scenario`` for ``duration_min`` minutes and record it.

    ``before_sample(k, control)`` is called before the controllers answer sample ``k``: a
    runtime change (e.g. ``control.src.stations[1].retune(tau_c)``) made there is what a
    ``ros2 param set`` between samples ``k - 1`` and ``k`` does to the nodes.

    ``mpc`` is a ready :class:`~tank_mpc.controller.LineMpc` to use (tests inject one with
    their own settings or formulation), else one is built from ``mpc_settings``. As the
    supervisor does, a result that reports the MPC failed switches the structure to
    ``fallback_structure`` from the next sample on (None: no fallback, the MPC alone).
    The scenario's ``model_area_m2`` (if any) is the controllers' area, its ``noise_m`` and
    ``seed`` the level sensors' noise.
    """
    structure = Structure.parse(structure)
    params = params.with_model_area(scenario.model_area_m2)
    noise = LevelNoise(scenario.noise_m, scenario.seed)
    fallback = (None if fallback_structure is None
                else Structure.parse(fallback_structure, src_only=True))
    plant = TankLine(params, initial_levels)
    applied = list(initial_flows) if initial_flows is not None else params.nominal_flows()
    control = LineControl(params.model_line(), dt_min, mpc, mpc_settings)
    conditions = Conditions.nominal(params, structure)
    disturbances = Disturbances.nominal(params)
    player = ScenarioPlayer(scenario)
    record = RunRecord(structure, scenario.name, params.n_tanks, dt_min)
    fallback_due = False
    for k in range(int(round(duration_min / dt_min))):
        t = k * dt_min
        conditions, fired = player.advance(conditions, t)
        disturbances = disturbances.apply_all(fired)
        plant.set_disturbances(disturbances.flow_maxima, disturbances.leaks_kg_min)
        if fallback_due:
            conditions = conditions.apply(Event(t, STRUCTURE, None, fallback))
        levels = plant.levels_m
        measured = plant.measured_levels(noise, k)
        if before_sample is not None:
            before_sample(k, control)
        setpoints, mpc_result = control.step(k * dt_min * 60.0, measured, conditions, applied)
        fallback_due = fallback is not None and mpc_result is not None and mpc_result.failed
        result = plant.step(setpoints, dt_min)
        applied = result.applied_flows_kg_min
        record.append(t, levels, applied, plant.flow_maxima_kg_min, conditions.tpm_setpoint,
                      conditions.level_setpoints, measured, disturbances.leaks_kg_min)
        record.setpoints.append(list(setpoints))
        record.mpc_results.append(mpc_result)
        for event in result.events:
            record.events.append({'t_min': event.t_min, 'tank': event.tank, 'kind': event.kind})
        if mpc_result is not None:
            record.diagnostics.setdefault('mpc_solve_time_s', []).append(
                mpc_result.solve_time_s)
    record.final_levels = list(plant.levels_m)
    record.overflow_kg = [float(x) for x in plant.total_overflow_kg]
    record.leaked_kg = [float(x) for x in plant.total_leaked_kg]
    return record
