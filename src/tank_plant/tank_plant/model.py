r"""Tanks in series: the one plant model used by the simulator, the plant node and the MPC.

Units: time in minutes, flows in kg/min, levels in m, areas in m^2, density in kg/m^3.

Tank ``i`` (``i = 1..N``) is fed by flow ``q_{i-1}`` and drained by ``q_i``; ``q_0`` is the
line's inlet (the throughput manipulator at its nominal place) and ``q_N`` its outlet
(report eq. 23):

.. math::

    \frac{dh_i}{dt} = \frac{q_{i-1} - q_i}{\rho A_i}

or, for all tanks at once, ``dh/dt = B q`` with the ``N x (N+1)`` matrix
``B[i, i] = 1/(rho A_i)``, ``B[i, i+1] = -1/(rho A_i)`` (:meth:`LineParams.flow_to_level_rate`).

Flows are piecewise constant over a sample, so the model is integrated exactly: a level is
linear in time until it reaches a physical limit. Two limits are physical, not control:

* a tank that runs dry (``h = 0``) cannot deliver more outflow than its inflow;
* a full tank (``h = height``) overflows: the excess inflow leaves as overflow, not downstream.

Both are reported as :class:`PlantEvent` (edge-triggered, with the time they start) and mass
is conserved: ``sum(q_0) dt = sum(rho A_i dh_i) + sum(q_N) dt + overflow``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import List, Mapping, Optional, Sequence, Tuple

# The event names are part of the topic contract (the plant publishes them).
from tank_msgs_py.contract import DRY, OVERFLOW

RHO_WATER_KG_M3 = 1000.0
TANK_DIAMETER_M = 8.0
#: The report's area used for the tuning of appendix B (eq. 46); the process itself has pi*4^2.
REPORT_TUNING_AREA_M2 = 55.2655
Q_MIN_KG_MIN = 0.0
Q_MAX_KG_MIN = 9000.0
H_NOMINAL_M = 4.0
Q_NOMINAL_KG_MIN = 4500.0
#: Tank height: the report gives none. 8 m puts the nominal 4 m level at mid-height, so a
#: downstream plug with an uncontrolled TPM (1000 kg/min surplus) overflows after ~200 min.
TANK_HEIGHT_M = 8.0


@dataclass(frozen=True)
class LineParams:
    """Physical parameters of ``n_tanks`` tanks in series (report section 3.2, table 1)."""

    n_tanks: int = 3
    rho_kg_m3: float = RHO_WATER_KG_M3
    #: Bottom area of each tank [m^2]; ``None`` means pi*(D/2)^2 with D = 8 m for every tank.
    areas_m2: Optional[Tuple[float, ...]] = None
    #: Height of each tank [m]; ``None`` means TANK_HEIGHT_M for every tank.
    heights_m: Optional[Tuple[float, ...]] = None
    q_min_kg_min: float = Q_MIN_KG_MIN
    q_max_kg_min: float = Q_MAX_KG_MIN
    h_nominal_m: float = H_NOMINAL_M
    q_nominal_kg_min: float = Q_NOMINAL_KG_MIN

    def __post_init__(self):
        if int(self.n_tanks) != self.n_tanks or self.n_tanks < 1:
            raise ValueError(f'n_tanks must be a positive integer, got {self.n_tanks!r}')
        area = math.pi * (TANK_DIAMETER_M / 2.0) ** 2
        areas = self.areas_m2 if self.areas_m2 is not None else (area,) * self.n_tanks
        heights = self.heights_m if self.heights_m is not None else (TANK_HEIGHT_M,) * self.n_tanks
        object.__setattr__(self, 'areas_m2', tuple(float(a) for a in areas))
        object.__setattr__(self, 'heights_m', tuple(float(h) for h in heights))
        for name, values in (('areas_m2', self.areas_m2), ('heights_m', self.heights_m)):
            if len(values) != self.n_tanks:
                raise ValueError(f'{name} needs {self.n_tanks} values, got {len(values)}')
            if not all(math.isfinite(v) and v > 0 for v in values):
                raise ValueError(f'{name} must be finite and positive, got {values}')
        if not 0.0 <= self.q_min_kg_min < self.q_max_kg_min:
            raise ValueError('need 0 <= q_min_kg_min < q_max_kg_min')
        if not (math.isfinite(self.rho_kg_m3) and self.rho_kg_m3 > 0):
            raise ValueError(f'rho_kg_m3 must be finite and positive, got {self.rho_kg_m3}')

    @classmethod
    def from_parameters(cls, values: Mapping) -> 'LineParams':
        """The line of a node's parameter values (tank_msgs_py.params.LINE_PARAMETERS).

        Empty ``areas_m2`` / ``heights_m`` mean the defaults; ValueError if inconsistent.
        """
        return cls(n_tanks=int(values['n_tanks']),
                   areas_m2=tuple(values.get('areas_m2') or ()) or None,
                   heights_m=tuple(values.get('heights_m') or ()) or None,
                   q_max_kg_min=float(values.get('q_max_kg_min', Q_MAX_KG_MIN)))

    def parameters(self) -> dict:
        """The LINE_PARAMETERS values (without dt_s) that rebuild this line on a node."""
        return {'n_tanks': self.n_tanks, 'areas_m2': list(self.areas_m2),
                'heights_m': list(self.heights_m), 'q_max_kg_min': self.q_max_kg_min}

    @property
    def n_flows(self) -> int:
        """Number of flows q_0..q_N."""
        return self.n_tanks + 1

    @property
    def capacities_kg_per_m(self) -> Tuple[float, ...]:
        """Mass per metre of level, rho*A_i [kg/m]."""
        return tuple(self.rho_kg_m3 * a for a in self.areas_m2)

    def flow_to_level_rate(self) -> List[List[float]]:
        """Matrix B [m/kg] of dh/dt = B q, N rows and N+1 columns (report eq. 23)."""
        b = [[0.0] * self.n_flows for _ in range(self.n_tanks)]
        for i, cap in enumerate(self.capacities_kg_per_m):
            b[i][i] = 1.0 / cap
            b[i][i + 1] = -1.0 / cap
        return b

    def nominal_levels(self) -> List[float]:
        return [self.h_nominal_m] * self.n_tanks

    def nominal_flows(self) -> List[float]:
        return [self.q_nominal_kg_min] * self.n_flows

    def default_flow_maxima(self) -> List[float]:
        return [self.q_max_kg_min] * self.n_flows


def level_rates(params: LineParams, flows_kg_min: Sequence[float]) -> List[float]:
    """dh_i/dt [m/min] for the flows q_0..q_N [kg/min] (eq. 23), no physical limits."""
    caps = params.capacities_kg_per_m
    return [(flows_kg_min[i] - flows_kg_min[i + 1]) / caps[i] for i in range(params.n_tanks)]


@dataclass(frozen=True)
class PlantEvent:
    """A physical limit reached: ``kind`` is 'overflow' or 'dry', ``tank`` is 1-based."""

    t_min: float
    tank: int
    kind: str


@dataclass
class StepResult:
    """What one sample did: mean delivered flows, overflow per tank and new events."""

    applied_flows_kg_min: List[float]
    overflow_kg: List[float]
    events: List[PlantEvent] = field(default_factory=list)


def _tank_segments(h0, cap, height, inflow_segments, q_out):
    """Integrate one tank exactly over piecewise-constant inflow segments.

    ``inflow_segments`` is a list of (duration_min, inflow_kg_min). The outflow demand
    ``q_out`` is constant. Returns (h_end, outflow_segments, overflow_kg, went_dry, overflowed).
    """
    h = h0
    out_segments = []
    overflow = 0.0
    went_dry = overflowed = False
    for duration, q_in in inflow_segments:
        left = duration
        while left > 0.0:
            rate = (q_in - q_out) / cap
            if h <= 0.0 and rate <= 0.0:
                # Dry: the tank passes on what comes in, never more.
                out_segments.append((left, q_in))
                h = 0.0
                went_dry = went_dry or rate < 0.0
                break
            if h >= height and rate >= 0.0:
                # Full: the surplus leaves as overflow.
                out_segments.append((left, q_out))
                overflow += (q_in - q_out) * left
                h = height
                overflowed = overflowed or rate > 0.0
                break
            h_next = h + rate * left
            if h_next < 0.0:
                t_hit = -h / rate
                out_segments.append((t_hit, q_out))
                h, left = 0.0, left - t_hit
            elif h_next > height:
                t_hit = (height - h) / rate
                out_segments.append((t_hit, q_out))
                h, left = height, left - t_hit
            else:
                out_segments.append((left, q_out))
                h, left = h_next, 0.0
    return h, out_segments, overflow, went_dry, overflowed


class TankLine:
    """The plant: levels as state, stepped with piecewise-constant flow setpoints.

    Flow setpoints are clipped to ``[q_min, flow_maxima[i]]``: a plug (a lowered maximum) is
    physical, the flow cannot exceed it whatever the controller asks.
    """

    def __init__(self, params: LineParams, levels_m: Optional[Sequence[float]] = None,
                 t_min: float = 0.0):
        self.params = params
        levels = list(levels_m) if levels_m is not None else params.nominal_levels()
        if len(levels) != params.n_tanks:
            raise ValueError(f'need {params.n_tanks} initial levels, got {len(levels)}')
        for h, top in zip(levels, params.heights_m):
            if not (math.isfinite(h) and 0.0 <= h <= top):
                raise ValueError(f'initial level {h} outside 0..{top} m')
        self.levels_m = [float(h) for h in levels]
        self.t_min = float(t_min)
        self.flow_maxima_kg_min = params.default_flow_maxima()
        self._caps = params.capacities_kg_per_m
        self._dry = [False] * params.n_tanks
        self._full = [False] * params.n_tanks
        self.total_overflow_kg = [0.0] * params.n_tanks

    def state(self) -> dict:
        """The plant's state as plain data (a checkpoint: levels, limits, events, overflow)."""
        return {'levels_m': list(self.levels_m), 't_min': self.t_min,
                'flow_maxima_kg_min': list(self.flow_maxima_kg_min), 'dry': list(self._dry),
                'full': list(self._full), 'total_overflow_kg': list(self.total_overflow_kg)}

    def restore(self, state: dict) -> None:
        """Continue from :meth:`state` of a line with the same parameters."""
        n = self.params.n_tanks
        if len(state['levels_m']) != n or len(state['flow_maxima_kg_min']) != n + 1:
            raise ValueError(f'a saved state of another line (not {n} tanks)')
        self.levels_m = [float(h) for h in state['levels_m']]
        self.t_min = float(state['t_min'])
        for j, q_max in enumerate(state['flow_maxima_kg_min']):
            self.set_flow_maximum(j, q_max)
        self._dry = [bool(x) for x in state['dry']]
        self._full = [bool(x) for x in state['full']]
        self.total_overflow_kg = [float(x) for x in state['total_overflow_kg']]

    def set_flow_maximum(self, index: int, value_kg_min: float) -> None:
        """Lower (plug) or restore the maximum of flow q_index [kg/min]."""
        if not 0 <= index < self.params.n_flows:
            raise ValueError(f'flow index {index} outside 0..{self.params.n_tanks}')
        if not (math.isfinite(value_kg_min)
                and self.params.q_min_kg_min <= value_kg_min <= self.params.q_max_kg_min):
            raise ValueError(f'flow maximum {value_kg_min} outside '
                             f'{self.params.q_min_kg_min}..{self.params.q_max_kg_min} kg/min')
        self.flow_maxima_kg_min[index] = float(value_kg_min)

    def clip_flows(self, setpoints_kg_min: Sequence[float]) -> List[float]:
        """The flows the valves can deliver: each setpoint clipped to [q_min, its maximum]."""
        q_min = self.params.q_min_kg_min
        return [min(max(q, q_min), q_max)
                for q, q_max in zip(setpoints_kg_min, self.flow_maxima_kg_min)]

    def step(self, setpoints_kg_min: Sequence[float], dt_min: float) -> StepResult:
        """Advance ``dt_min`` minutes with constant flow setpoints q_0..q_N [kg/min]."""
        n = self.params.n_tanks
        if len(setpoints_kg_min) != n + 1:
            raise ValueError(f'need {n + 1} flow setpoints, got {len(setpoints_kg_min)}')
        if not (math.isfinite(dt_min) and dt_min > 0):
            raise ValueError(f'sample time must be finite and positive, got {dt_min} min')
        if not all(math.isfinite(q) for q in setpoints_kg_min):
            raise ValueError(f'flow setpoints must be finite, got {list(setpoints_kg_min)}')
        q = self.clip_flows(setpoints_kg_min)
        caps, heights, levels = self._caps, self.params.heights_m, self.levels_m
        # Fast path: no tank reaches a limit during the sample, the update is the exact
        # linear one. Otherwise integrate tank by tank, downstream, with the outflow
        # segments of a tank as the inflow segments of the next.
        new = [levels[i] + (q[i] - q[i + 1]) * dt_min / caps[i] for i in range(n)]
        overflow = [0.0] * n
        events = []
        if all(0.0 < h < top for h, top in zip(new, heights)):
            applied = q
            self._dry = [False] * n
            self._full = [False] * n
        else:
            applied = [q[0]]
            segments = [(dt_min, q[0])]
            for i in range(n):
                h, segments, spill, dry, full = _tank_segments(
                    levels[i], caps[i], heights[i], segments, q[i + 1])
                new[i] = h
                overflow[i] = spill
                applied.append(sum(d * f for d, f in segments) / dt_min)
                if dry and not self._dry[i]:
                    events.append(PlantEvent(self.t_min, i + 1, DRY))
                if full and not self._full[i]:
                    events.append(PlantEvent(self.t_min, i + 1, OVERFLOW))
                self._dry[i], self._full[i] = dry, full
                self.total_overflow_kg[i] += spill
        self.levels_m = new
        self.t_min += dt_min
        return StepResult(list(applied), overflow, events)

    def mass_kg(self) -> float:
        """Liquid in the line [kg]."""
        return sum(h * c for h, c in zip(self.levels_m, self._caps))
