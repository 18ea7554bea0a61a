"""The in-process closed loop: plant, control structure and scenario in one process.

One sample ``k`` at ``t_k = k dt``, exactly as the distributed system does it over topics:

1. the scenario's events due at ``t_k`` change the conditions and the disturbances: a
   measured plug reaches the plant and the controllers at the same sample (the report's
   plug is known, it sets the manual setpoint); an unmeasured plug and a leak reach the
   plant alone (tank_plant.scenario.Disturbances); the supervisor's MPC fallback, if the MPC
   reported itself failed, changes the structure (the supervisor node's own rule,
   tank_supervisor.supervision.Supervision);
2. the controllers answer sample ``k`` from the *measured* levels (the true ones with the
   scenario's sensor noise, tank_plant.model.LevelNoise), the applied flows and the
   conditions, with the line as they model it (LineParams.model_line: the model area),
   through the same protocol objects the nodes use
   (tank_src_controllers.protocol.SrcLine for the stations, tank_mpc.protocol.MpcProtocol
   for the MPC): the conditions' structure says which one drives;
3. the plant integrates over ``[t_k, t_k + dt)`` and reports the delivered flows and events
   (the plant node's own rule, tank_plant.plant_loop.PlantLoop);
4. with ``alarms``, the alarm system judges the sample from what the alarm node receives
   (the readings, the delivered flows, the conditions, the MPC's fallback:
   tank_alarms.line_alarms.LineAlarms).

Every structure runs here, the MPC included; :func:`simulate` returns a
:class:`~tank_sim.record.RunRecord` with, besides the time series, the setpoints asked for
and (for the MPC) every sample's :class:`~tank_mpc.controller.MpcResult`.
"""
from __future__ import annotations

from typing import Callable, Optional, Sequence

from tank_msgs_py import command_codec
from tank_msgs_py.contract import DEFAULT_FALLBACK, Structure
from tank_plant.model import LevelNoise, LineParams
from tank_plant.plant_loop import PlantLoop
from tank_plant.scenario import Conditions, Scenario
from tank_src_controllers.protocol import SrcLine
from tank_supervisor.supervision import Supervision

from tank_sim.record import RunRecord

DEFAULT_DT_MIN = 10.0 / 60.0
DEFAULT_DURATION_MIN = 300.0


class LineControl:
    """The control of the whole line: the SRC stations and, when asked for, the MPC.

    Which one drives at a sample is the structure of that sample's conditions, as on the
    topics. Switching between SRC structures is bumpless (stations seed the new law from the
    applied flows); the MPC starts from a reset controller, and stations coming back from it
    start from the applied flows. Its time is virtual, as in lockstep: the MPC's solves are
    judged by their status, never by their wall time (``LineMpc.real_time`` False, also on an
    MPC given to it), so a run's control does not depend on the machine's load.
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
            mpc = self._mpc or LineMpc(self.params, self._mpc_settings or MpcSettings(),
                                       real_time=False)
            mpc.real_time = False
            self._mpc_protocol = MpcProtocol(mpc, self.dt_s)
        return self._mpc_protocol

    def step(self, t_s: float, levels: Sequence[float], conditions: Conditions,
             applied_flows: Sequence[float]):
        """(setpoints q_0..q_N, MpcResult or None) for sample ``t_s``."""
        setpoints = self.src.step(t_s, levels, conditions, applied_flows)
        if setpoints is not None:
            return setpoints, None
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
             before_sample: Optional[Callable[[int, 'LineControl'], None]] = None,
             alarms: bool = False) -> RunRecord:
    """Run ``structure`` on ``scenario`` for ``duration_min`` minutes and record it.

    ``before_sample(k, control)`` is called before the controllers answer sample ``k``: a
    runtime change (e.g. ``control.src.stations[1].retune(tau_c)``) made there is what a
    ``ros2 param set`` between samples ``k - 1`` and ``k`` does to the nodes.

    ``mpc`` is a ready :class:`~tank_mpc.controller.LineMpc` to use (tests inject one with
    their own settings or formulation), else one is built from ``mpc_settings``. As the
    supervisor does, a result that reports the MPC failed switches the structure to
    ``fallback_structure`` from the next sample on (None: no fallback, the MPC alone).
    The scenario's ``model_area_m2`` (if any) is the controllers' area, its ``noise_m`` and
    ``seed`` the level sensors' noise. ``alarms``: run the alarm system too (the record's
    ``alarms``: its events); off, the loop is the control alone (what the simulator's
    benchmark measures).
    """
    structure = Structure.parse(structure)
    params = params.with_model_area(scenario.model_area_m2)
    noise = LevelNoise(scenario.noise_m, scenario.seed)
    # The plant's and the supervisor's rules, as their nodes run them.
    plant = PlantLoop(params, dt_min * 60.0, noise, initial_levels, initial_flows)
    supervision = Supervision(params, scenario, structure, fallback_structure)
    control = LineControl(params.model_line(), dt_min, mpc, mpc_settings)
    record = RunRecord(structure, scenario.name, params.n_tanks, dt_min)
    alarm_system = None
    if alarms:
        from tank_alarms.line_alarms import LineAlarms   # the control loop needs none of it
        alarm_system = LineAlarms(params, dt_min * 60.0)
    record.alarms = [] if alarms else None
    for k in range(int(round(duration_min / dt_min))):
        t = k * dt_min
        supervision.sample(k, dt_min)
        conditions, disturbances = supervision.conditions, supervision.disturbances
        reading = plant.reading()
        if alarm_system is not None:
            record.alarms += alarm_system.sample(reading.t_s, reading.measured_m,
                                                 reading.applied_kg_min, conditions)
        if before_sample is not None:
            before_sample(k, control)
        setpoints, mpc_result = control.step(reading.t_s, reading.measured_m, conditions,
                                             reading.applied_kg_min)
        if mpc_result is not None and mpc_result.failed and supervision.fall_back():
            # From the next sample on, as the supervisor announces it.
            if alarm_system is not None:
                record.alarms += alarm_system.fallback(
                    command_codec.fallback_text('MPC failed', fallback_structure),
                    t_s=reading.t_s + dt_min * 60.0)
        result = plant.step(setpoints, disturbances)
        record.append(t, reading.true_m, plant.applied, plant.applied_maxima,
                      conditions.tpm_setpoint, conditions.level_setpoints,
                      reading.measured_m, disturbances.leaks_kg_min)
        record.setpoints.append(setpoints)   # a new list each sample (LineControl.step)
        record.mpc_results.append(mpc_result)
        for event in result.events:
            record.events.append({'t_min': event.t_min, 'tank': event.tank, 'kind': event.kind})
        if mpc_result is not None:
            record.diagnostics.setdefault('mpc_solve_time_s', []).append(
                mpc_result.solve_time_s)
    line = plant.line
    record.final_levels = list(line.levels_m)
    record.overflow_kg = [float(x) for x in line.total_overflow_kg]
    record.leaked_kg = [float(x) for x in line.total_leaked_kg]
    return record
