"""The plant's per-sample rule (pure, no rclpy): the plant node and the in-process simulator
(tank_sim.closed_loop) both run a :class:`PlantLoop`.

Sample ``k`` at ``t_k = k dt``:

1. :meth:`PlantLoop.reading` is what the plant publishes for it: the transmitters' readings
   (the levels with the noise and the faults in force, tank_plant.model.LevelNoise and
   tank_plant.sensors), the true levels, the flows delivered over the previous sample and
   the maxima they were delivered under;
2. :meth:`PlantLoop.step` integrates over ``[t_k, t_k+1)``: the sample's disturbances (the
   true flow maxima, leaks and transmitter faults) first, so a fault stamped ``t_k`` shows
   from the reading of ``k + 1`` on, then the setpoints, each clipped to its maximum.

:meth:`~PlantLoop.state` and :meth:`~PlantLoop.restore` carry it across a restart of its
node: the tanks are the physical process, they do not jump back to nominal.
"""
from __future__ import annotations

from typing import List, NamedTuple, Optional, Sequence, Tuple

from tank_msgs_py import records

from tank_plant.model import LevelNoise, LineParams, StepResult, TankLine
from tank_plant.scenario import Disturbances


class Reading(NamedTuple):
    """What the plant publishes for sample ``k``."""

    t_s: float
    #: The transmitters' readings [m] (NaN: lost).
    measured_m: Tuple[float, ...]
    #: The true levels [m] (the plant's truth: no controller reads them).
    true_m: Tuple[float, ...]
    #: q_0..q_N delivered over the previous sample [kg/min].
    applied_kg_min: Tuple[float, ...]
    #: The maxima those flows were delivered under [kg/min].
    applied_maxima_kg_min: Tuple[float, ...]
    #: contract.READING_* per reading (None: good unless NaN, the model's transmitters).
    qualities: Optional[Tuple[int, ...]] = None


class PlantLoop:
    """The tank line sampled every ``dt_s`` seconds, as its node and the simulator run it."""

    def __init__(self, params: LineParams, dt_s: float, noise: LevelNoise,
                 initial_levels: Optional[Sequence[float]] = None,
                 initial_flows: Optional[Sequence[float]] = None):
        self.line = TankLine(params, initial_levels)
        self.noise = noise
        self.dt_s = float(dt_s)
        #: The sample to publish next.
        self.k = 0
        self.applied: List[float] = [float(q) for q in (
            params.nominal_flows() if initial_flows is None else initial_flows)]
        self.applied_maxima: List[float] = list(self.line.flow_maxima_kg_min)
        #: The disturbances applied last (a sample that brings the same ones changes nothing).
        self._disturbances: Optional[Disturbances] = None

    @property
    def t_s(self) -> float:
        """Stamp of sample ``k`` [s]."""
        return self.k * self.dt_s

    @property
    def dt_min(self) -> float:
        return self.dt_s / 60.0

    def reading(self) -> Reading:
        """Sample ``k`` as the plant publishes it."""
        line = self.line
        # Every field in order (tank_msgs_py.records: no generated __new__ per sample).
        return records.from_fields(Reading, (self.k * self.dt_s,
                                             tuple(line.measured_levels(self.noise, self.k)),
                                             tuple(line.levels_m), tuple(self.applied),
                                             tuple(self.applied_maxima), None))

    def step(self, setpoints_kg_min: Sequence[float],
             disturbances: Optional[Disturbances] = None) -> StepResult:
        """Integrate sample ``k`` with ``disturbances`` (None: those in force) and the
        setpoints q_0..q_N [kg/min]; then ``k`` is the next sample."""
        if disturbances is not None and disturbances is not self._disturbances:
            self._disturbances = disturbances
            self.line.set_disturbances(disturbances.flow_maxima, disturbances.leaks_kg_min,
                                       disturbances.sensor_faults)
        self.applied_maxima = list(self.line.flow_maxima_kg_min)
        result = self.line.step(setpoints_kg_min, self.dt_min)
        self.applied = list(result.applied_flows_kg_min)
        self.k += 1
        return result

    def state(self) -> dict:
        """The sample to publish, the tanks and the flows delivered into them."""
        return {'k': self.k, 'line': self.line.state(), 'applied': list(self.applied),
                'applied_maxima': list(self.applied_maxima)}

    def restore(self, state: dict) -> None:
        """Continue from :meth:`state` (a restarted plant: the tanks kept their levels)."""
        self.line.restore(state['line'])
        self._disturbances = None
        self.k = int(state['k'])
        self.applied = [float(q) for q in state['applied']]
        self.applied_maxima = [float(q) for q in state['applied_maxima']]
