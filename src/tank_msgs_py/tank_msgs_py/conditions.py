"""The conditions the controllers are told: one type for the scenario, the supervisor, the
topic and every controller (pure, no rclpy).

The supervisor's :class:`~tank_supervisor.supervision.Supervision` advances them by the
scenario's events and the operator's commands (:meth:`Conditions.apply`); it publishes them
stamped with the sample on ``contract.CONDITIONS`` (tank_msgs_py.codec packs and unpacks
them: ``(t_s, Conditions)``); the stations, the MPC and the plant read the same fields in
process and over the topic.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Optional, Tuple

#: The event kinds that change the conditions (tank_plant.scenario has every kind).
FLOW_MAX = 'flow_max'
TPM_SETPOINT = 'tpm_setpoint'
LEVEL_SETPOINT = 'level_setpoint'
STRUCTURE = 'structure'


@dataclass(frozen=True)
class Conditions:
    """Operating conditions set from outside the control loop (operator or scenario)."""

    flow_maxima: Tuple[float, ...]       # q_0..q_N maxima [kg/min]
    tpm_setpoint: float                  # throughput setpoint [kg/min]
    level_setpoints: Tuple[float, ...]   # h_1..h_N setpoints [m]
    structure: Optional[str] = None      # control structure asked for, None: unchanged

    @classmethod
    def nominal(cls, params, structure: Optional[str] = None) -> 'Conditions':
        """The design point of ``params`` (a tank_plant.model.LineParams)."""
        return cls(tuple(params.default_flow_maxima()), params.q_nominal_kg_min,
                   tuple(params.nominal_levels()), structure)

    @property
    def capacity_kg_min(self) -> float:
        """The line's capacity: the smallest flow maximum and the TPM setpoint."""
        return min(min(self.flow_maxima), self.tpm_setpoint)

    def apply(self, event) -> 'Conditions':
        """The conditions after ``event`` (a tank_plant.scenario.Event); unmeasured plugs,
        leaks and sensor faults change nothing here."""
        if not event.known_to_controllers:
            return self
        if event.kind == FLOW_MAX:
            maxima = list(self.flow_maxima)
            maxima[event.target] = float(event.value)
            return replace(self, flow_maxima=tuple(maxima))
        if event.kind == TPM_SETPOINT:
            return replace(self, tpm_setpoint=float(event.value))
        if event.kind == LEVEL_SETPOINT:
            setpoints = list(self.level_setpoints)
            setpoints[event.target - 1] = float(event.value)
            return replace(self, level_setpoints=tuple(setpoints))
        if event.kind == STRUCTURE:
            return replace(self, structure=str(event.value))
        raise ValueError(f'an event of kind {event.kind!r} is not a change of conditions')
