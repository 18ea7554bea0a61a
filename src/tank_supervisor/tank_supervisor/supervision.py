"""The supervisor's per-sample rule (pure, no rclpy): the node and the in-process simulator
(tank_sim.closed_loop) both run a :class:`Supervision`, as the stations share
tank_src_controllers.protocol.

At each sample ``k`` (``t_k = k dt``), :meth:`Supervision.sample`:

1. fires the scenario's events due at ``t_k``: a measured plug changes the conditions (what
   the controllers are told) and the disturbances (what the plant does); an unmeasured plug,
   a leak and a sensor fault the disturbances alone (tank_plant.scenario);
2. applies the commands queued since the last sample, in the order they came: the
   operator's (each checked when it came, tank_plant.commands) and the MPC fallback
   (:meth:`Supervision.fall_back`, when the MPC failed or was lost).

:meth:`~Supervision.state` and :meth:`~Supervision.restore` carry it across a restart of its
node: a plug stays, a fired event does not fire again, a queued command still applies.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Dict, List, Optional, Tuple

from tank_msgs_py import codec
from tank_msgs_py.contract import Structure
from tank_plant.commands import command_event
from tank_plant.model import LineParams
from tank_plant.scenario import (Conditions, Disturbances, Event, Scenario, ScenarioPlayer,
                                 STRUCTURE)
from tank_plant.sensors import SensorFault


@dataclass(frozen=True)
class SampleChanges:
    """What changed the conditions and disturbances of a sample."""

    #: The scenario's events that fired.
    fired: Tuple[Event, ...]
    #: The queued commands that applied (the MPC fallback among them).
    commands: Tuple[Event, ...]
    #: The structure before the sample (it changed if the conditions' differs).
    structure_before: str


class Supervision:
    """The conditions and disturbances of each sample, from a scenario and commands."""

    def __init__(self, params: LineParams, scenario: Scenario, structure: str,
                 fallback: Optional[str] = None, tpm_setpoint_kg_min: Optional[float] = None,
                 unmeasured: bool = False):
        """``fallback``: the SRC structure to fall back to from a failed MPC (None: none).
        ``unmeasured``: every plug, the scenario's and the commanded, reaches the plant
        alone."""
        self.params = params
        self.unmeasured = unmeasured
        self.scenario = scenario.unmeasured() if unmeasured else scenario
        self.player = ScenarioPlayer(self.scenario)
        self.fallback = (None if fallback is None
                         else Structure.parse(fallback, src_only=True))
        conditions = Conditions.nominal(params, structure)
        if tpm_setpoint_kg_min is not None:
            conditions = replace(conditions, tpm_setpoint=tpm_setpoint_kg_min)
        self.conditions = conditions
        self.disturbances = Disturbances.nominal(params)
        #: Checked commands, applied at the next sample.
        self.pending: List[Event] = []
        #: The (immutable) changes of a sample that changed nothing, per structure.
        self._quiet: Dict[str, SampleChanges] = {}

    # --- between samples ----------------------------------------------------------------

    def command(self, topic: str, data: Any, limits: codec.LineLimits) -> Event:
        """Check an operator command (tank_plant.commands) and queue its event.

        :raises codec.InvalidMessage: refused; nothing is queued.
        """
        event = command_event(topic, data, limits, self.unmeasured)
        self.pending.append(event)
        return event

    def fall_back(self) -> bool:
        """Queue the switch from the MPC to the fallback structure; whether it was queued
        (not while another structure drives, not twice, not without a fallback)."""
        if self.fallback is None or self.conditions.structure != Structure.MPC:
            return False
        event = Event(0.0, STRUCTURE, None, self.fallback)
        if event in self.pending:
            return False
        self.pending.append(event)
        return True

    # --- the sample ---------------------------------------------------------------------

    def sample(self, k: int, dt_min: float) -> SampleChanges:
        """Advance to sample ``k`` (at ``k dt_min`` minutes, the scenario's clock)."""
        before = self.conditions.structure
        self.conditions, fired = self.player.advance(self.conditions, k * dt_min)
        if not fired and not self.pending:
            # Most samples: nothing due, nothing queued, nothing changes.
            quiet = self._quiet.get(before)
            if quiet is None:
                quiet = self._quiet[before] = SampleChanges((), (), before)
            return quiet
        commands, self.pending = tuple(self.pending), []
        self.disturbances = self.disturbances.apply_all(list(fired) + list(commands))
        for event in commands:
            self.conditions = self.conditions.apply(event)
        return SampleChanges(tuple(fired), commands, before)

    # --- checkpoint ---------------------------------------------------------------------

    def state(self) -> dict:
        """The conditions in force, the disturbances, the scenario's progress and the queue."""
        c, d = self.conditions, self.disturbances
        return {'conditions': {'flow_maxima': list(c.flow_maxima),
                               'tpm_setpoint': c.tpm_setpoint,
                               'level_setpoints': list(c.level_setpoints),
                               'structure': str(c.structure)},
                'disturbances': {'flow_maxima': list(d.flow_maxima),
                                 'leaks_kg_min': list(d.leaks_kg_min),
                                 'sensor_faults': [[f.mode, f.value_m]
                                                   for f in d.sensor_faults]},
                'fired': self.player.fired,
                'pending': [[e.t_min, e.kind, e.target, e.value, e.measured, e.mode]
                            for e in self.pending]}

    def restore(self, state: dict) -> None:
        """Continue from :meth:`state`: a plug stays, fired events do not fire again."""
        c = state['conditions']
        self.conditions = Conditions(tuple(c['flow_maxima']), float(c['tpm_setpoint']),
                                     tuple(c['level_setpoints']),
                                     Structure.parse(c['structure']))
        d = state.get('disturbances')
        self.disturbances = (Disturbances(tuple(d['flow_maxima']), tuple(d['leaks_kg_min']),
                                          tuple(SensorFault(m, v) for m, v in
                                                d.get('sensor_faults', ())))
                             if d is not None else Disturbances(self.conditions.flow_maxima,
                                                                (0.0,) * self.params.n_tanks))
        self.player.skip(int(state['fired']))
        self.pending = [Event(*e) for e in state['pending']]
