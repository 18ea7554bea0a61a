r"""Tanks in series: the one plant model used by the simulator, the plant node and the MPC.

Units: time in minutes, flows in kg/min, levels in m, areas in m^2, density in kg/m^3.

Tank ``i`` (``i = 1..N``) is fed by flow ``q_{i-1}`` and drained by ``q_i``; ``q_0`` is the
line's inlet (the throughput manipulator at its nominal place) and ``q_N`` its outlet
(report eq. 23):

.. math::

    \frac{dh_i}{dt} = \frac{q_{i-1} - q_i - l_i}{\rho A_i}

with ``l_i`` [kg/min] an unmeasured leak out of tank ``i`` (0 unless a scenario opens one;
no controller sees it), or, for all tanks at once and without leaks, ``dh/dt = B q`` with the
``N x (N+1)`` matrix
``B[i, i] = 1/(rho A_i)``, ``B[i, i+1] = -1/(rho A_i)`` (:meth:`LineParams.flow_to_level_rate`).

Flows are piecewise constant over a sample, so the model is integrated exactly: a level is
linear in time until it reaches a physical limit. Two limits are physical, not control:

* a tank that runs dry (``h = 0``) cannot deliver more outflow than its inflow;
* a full tank (``h = height``) overflows: the excess inflow leaves as overflow, not downstream.

Both are reported as :class:`PlantEvent` (edge-triggered, with the time they start) and mass
is conserved: ``sum(q_0) dt = sum(rho A_i dh_i) + sum(q_N) dt + overflow + leaked``. A leak is
a hole at the bottom: a dry tank loses its inflow to the leak first, the outlet gets the rest.

The controllers model the line with their own areas (``model_areas_m2``, model error), the
plant keeps its own: :meth:`LineParams.model_line` is the line as the controllers see it.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
import math
from typing import List, Mapping, Optional, Sequence, Tuple

# The event names are part of the topic contract (the plant publishes them).
from tank_msgs_py.contract import DRY, OVERFLOW
# The report's flow bound: one number for the model and every node's parameter table.
from tank_msgs_py.param_table import Q_MAX_DEFAULT_KG_MIN as Q_MAX_KG_MIN
from tank_plant.sensors import Transmitters

RHO_WATER_KG_M3 = 1000.0
TANK_DIAMETER_M = 8.0
#: The report's area used for the tuning of appendix B (eq. 46); the process itself has pi*4^2.
REPORT_TUNING_AREA_M2 = 55.2655
Q_MIN_KG_MIN = 0.0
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
    #: Areas the controllers tune and model with [m^2] (model error); ``None``: the plant's.
    model_areas_m2: Optional[Tuple[float, ...]] = None

    def __post_init__(self):
        if int(self.n_tanks) != self.n_tanks or self.n_tanks < 1:
            raise ValueError(f'n_tanks must be a positive integer, got {self.n_tanks!r}')
        area = math.pi * (TANK_DIAMETER_M / 2.0) ** 2
        areas = self.areas_m2 if self.areas_m2 is not None else (area,) * self.n_tanks
        heights = self.heights_m if self.heights_m is not None else (TANK_HEIGHT_M,) * self.n_tanks
        object.__setattr__(self, 'areas_m2', tuple(float(a) for a in areas))
        object.__setattr__(self, 'heights_m', tuple(float(h) for h in heights))
        model = self.model_areas_m2 if self.model_areas_m2 is not None else self.areas_m2
        object.__setattr__(self, 'model_areas_m2', tuple(float(a) for a in model))
        for name, values in (('areas_m2', self.areas_m2), ('heights_m', self.heights_m),
                             ('model_areas_m2', self.model_areas_m2)):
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

        Empty ``areas_m2`` / ``heights_m`` / ``model_areas_m2`` mean the defaults (the
        model areas: the plant's); one model area is every tank's; ValueError if
        inconsistent.
        """
        n = int(values['n_tanks'])
        model = tuple(values.get('model_areas_m2') or ()) or None
        if model is not None and len(model) == 1:
            model = model * n
        return cls(n_tanks=n,
                   areas_m2=tuple(values.get('areas_m2') or ()) or None,
                   heights_m=tuple(values.get('heights_m') or ()) or None,
                   q_max_kg_min=float(values.get('q_max_kg_min', Q_MAX_KG_MIN)),
                   model_areas_m2=model)

    def parameters(self) -> dict:
        """The LINE_PARAMETERS values (without dt_s) that rebuild this line on a node."""
        return {'n_tanks': self.n_tanks, 'areas_m2': list(self.areas_m2),
                'heights_m': list(self.heights_m), 'q_max_kg_min': self.q_max_kg_min,
                'model_areas_m2': [] if self.model_areas_m2 == self.areas_m2
                else list(self.model_areas_m2)}

    def with_model_area(self, area_m2: Optional[float]) -> 'LineParams':
        """This line with every tank's model area ``area_m2`` [m^2] (None: unchanged)."""
        if area_m2 is None:
            return self
        return replace(self, model_areas_m2=(float(area_m2),) * self.n_tanks)

    def model_line(self) -> 'LineParams':
        """The line as the controllers model it: the model areas as the areas.

        Stations tune their PI controllers with it (SIMC: Kc = rho A / tau_c) and the MPC
        predicts with it; the plant integrates with :attr:`areas_m2`.
        """
        return replace(self, areas_m2=self.model_areas_m2, model_areas_m2=None)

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


def revealed_flow_maximum(setpoint_kg_min: Optional[float], applied_kg_min: float,
                          tolerance_kg_min: float = 1e-6) -> float:
    """The flow maximum the valve feedback reveals [kg/min]: the inverse of clipping.

    The plant delivers ``min(setpoint, q_max)`` (:meth:`TankLine.clip_flows`), so a flow
    delivered below its setpoint shows a limit at the delivered flow (a plug nobody
    announced, or a tank that ran dry); one delivered as asked shows none (``inf``).
    ``setpoint_kg_min`` None (nothing asked yet): ``inf``.
    """
    if setpoint_kg_min is not None and applied_kg_min < setpoint_kg_min - tolerance_kg_min:
        return applied_kg_min
    return math.inf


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
    #: Mass each tank lost through its leak over the sample [kg].
    leaked_kg: List[float] = field(default_factory=list)


def _tank_segments(h0, cap, height, inflow_segments, q_out, leak=0.0):
    """Integrate one tank exactly over piecewise-constant inflow segments.

    ``inflow_segments`` is a list of (duration_min, inflow_kg_min). The outflow demand
    ``q_out`` and the leak ``leak`` [kg/min] are constant. Returns (h_end, outflow_segments,
    overflow_kg, leaked_kg, went_dry, overflowed).
    """
    h = h0
    out_segments = []
    overflow = leaked = 0.0
    went_dry = overflowed = False
    for duration, q_in in inflow_segments:
        left = duration
        while left > 0.0:
            rate = (q_in - q_out - leak) / cap
            if h <= 0.0 and rate <= 0.0:
                # Dry: the tank passes on what comes in, never more; the leak at the bottom
                # takes its share of the inflow first.
                lost = min(leak, q_in)
                out_segments.append((left, q_in - lost))
                leaked += lost * left
                h = 0.0
                went_dry = went_dry or rate < 0.0
                break
            if h >= height and rate >= 0.0:
                # Full: the surplus leaves as overflow.
                out_segments.append((left, q_out))
                overflow += (q_in - q_out - leak) * left
                leaked += leak * left
                h = height
                overflowed = overflowed or rate > 0.0
                break
            h_next = h + rate * left
            if h_next < 0.0:
                t_hit = -h / rate
                out_segments.append((t_hit, q_out))
                leaked += leak * t_hit
                h, left = 0.0, left - t_hit
            elif h_next > height:
                t_hit = (height - h) / rate
                out_segments.append((t_hit, q_out))
                leaked += leak * t_hit
                h, left = height, left - t_hit
            else:
                out_segments.append((left, q_out))
                leaked += leak * left
                h, left = h_next, 0.0
    return h, out_segments, overflow, leaked, went_dry, overflowed


class TankLine:
    """The plant: levels as state, stepped with piecewise-constant flow setpoints.

    Flow setpoints are clipped to ``[q_min, flow_maxima[i]]``: a plug (a lowered maximum) is
    physical, the flow cannot exceed it whatever the controller asks. ``leaks_kg_min[i]`` is
    the unmeasured outflow ``l_{i+1}`` of tank ``i+1`` (module docstring).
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
        self.leaks_kg_min = [0.0] * params.n_tanks
        self.total_leaked_kg = [0.0] * params.n_tanks
        #: The level transmitters and their faults (tank_plant.sensors).
        self.transmitters = Transmitters(params.heights_m)

    def state(self) -> dict:
        """The plant's state as plain data (a checkpoint: levels, limits, leaks, events)."""
        return {'levels_m': list(self.levels_m), 't_min': self.t_min,
                'flow_maxima_kg_min': list(self.flow_maxima_kg_min), 'dry': list(self._dry),
                'full': list(self._full), 'total_overflow_kg': list(self.total_overflow_kg),
                'leaks_kg_min': list(self.leaks_kg_min),
                'total_leaked_kg': list(self.total_leaked_kg),
                'transmitters': self.transmitters.state()}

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
        for i, leak in enumerate(state.get('leaks_kg_min', [0.0] * n), start=1):
            self.set_leak(i, leak)
        self.total_leaked_kg = [float(x) for x in state.get('total_leaked_kg', [0.0] * n)]
        if state.get('transmitters') is not None:
            self.transmitters.restore(state['transmitters'])

    def set_leak(self, tank: int, value_kg_min: float) -> None:
        """Open (value > 0) or close (0) the leak out of tank ``tank`` (1-based) [kg/min]."""
        if not 1 <= tank <= self.params.n_tanks:
            raise ValueError(f'tank {tank} outside 1..{self.params.n_tanks}')
        if not (math.isfinite(value_kg_min) and 0.0 <= value_kg_min <= self.params.q_max_kg_min):
            raise ValueError(f'leak {value_kg_min} outside 0..{self.params.q_max_kg_min} kg/min')
        self.leaks_kg_min[tank - 1] = float(value_kg_min)

    def set_disturbances(self, flow_maxima_kg_min: Sequence[float],
                         leaks_kg_min: Sequence[float], sensor_faults=None) -> None:
        """Apply the true flow maxima q_0..q_N and leaks l_1..l_N [kg/min] (the plant's truth:
        measured and unmeasured plugs alike) and, if given, the transmitters' faults
        (tank_plant.sensors.SensorFault per tank: from the next reading on)."""
        if len(flow_maxima_kg_min) != self.params.n_flows \
                or len(leaks_kg_min) != self.params.n_tanks:
            raise ValueError(f'need {self.params.n_flows} flow maxima and '
                             f'{self.params.n_tanks} leaks')
        for j, q_max in enumerate(flow_maxima_kg_min):
            self.set_flow_maximum(j, q_max)
        for i, leak in enumerate(leaks_kg_min, start=1):
            self.set_leak(i, leak)
        if sensor_faults is not None:
            self.transmitters.set_faults(sensor_faults)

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
        flows = []
        for q, q_max in zip(setpoints_kg_min, self.flow_maxima_kg_min):
            # min(max(q, q_min), q_max), written out: the builtins' comparisons in their
            # order, without two builtin calls per flow and sample.
            if q_min > q:
                q = q_min
            flows.append(q_max if q_max < q else q)
        return flows

    def step(self, setpoints_kg_min: Sequence[float], dt_min: float) -> StepResult:
        """Advance ``dt_min`` minutes with constant flow setpoints q_0..q_N [kg/min]."""
        n = self.params.n_tanks
        if len(setpoints_kg_min) != n + 1:
            raise ValueError(f'need {n + 1} flow setpoints, got {len(setpoints_kg_min)}')
        if not (math.isfinite(dt_min) and dt_min > 0):
            raise ValueError(f'sample time must be finite and positive, got {dt_min} min')
        if not all(map(math.isfinite, setpoints_kg_min)):
            raise ValueError(f'flow setpoints must be finite, got {list(setpoints_kg_min)}')
        q = self.clip_flows(setpoints_kg_min)
        caps, heights, levels = self._caps, self.params.heights_m, self.levels_m
        # Fast path: no tank reaches a limit during the sample, the update is the exact
        # linear one. Otherwise integrate tank by tank, downstream, with the outflow
        # segments of a tank as the inflow segments of the next.
        leaks = self.leaks_kg_min
        new = [levels[i] + (q[i] - q[i + 1] - leaks[i]) * dt_min / caps[i] for i in range(n)]
        overflow = [0.0] * n
        leaked = [leak * dt_min for leak in leaks]
        events = []
        for h, top in zip(new, heights):
            if not 0.0 < h < top:   # not strictly between empty and full
                inside = False
                break
        else:
            inside = True
        if inside:
            applied = q
            self._dry = [False] * n
            self._full = [False] * n
        else:
            applied = [q[0]]
            segments = [(dt_min, q[0])]
            for i in range(n):
                h, segments, spill, leaked[i], dry, full = _tank_segments(
                    levels[i], caps[i], heights[i], segments, q[i + 1], leaks[i])
                new[i] = h
                overflow[i] = spill
                applied.append(sum(d * f for d, f in segments) / dt_min)
                if dry and not self._dry[i]:
                    events.append(PlantEvent(self.t_min, i + 1, DRY))
                if full and not self._full[i]:
                    events.append(PlantEvent(self.t_min, i + 1, OVERFLOW))
                self._dry[i], self._full[i] = dry, full
                self.total_overflow_kg[i] += spill
        if any(leaks):   # without a leak every tank lost 0.0 kg: the totals stay as they are
            for i in range(n):
                self.total_leaked_kg[i] += leaked[i]
        self.levels_m = new
        self.t_min += dt_min
        return StepResult(applied, overflow, events, leaked)   # applied: a new list

    def measured_levels(self, noise: 'LevelNoise', k: int) -> List[float]:
        """What the level transmitters read at sample ``k`` [m]: the levels with the noise
        (:class:`LevelNoise`) and the faults in force (tank_plant.sensors; NaN: lost)."""
        return self.transmitters.read(noise.measure(self.levels_m, self.params.heights_m, k),
                                      k)

    def mass_kg(self) -> float:
        """Liquid in the line [kg]."""
        return sum(h * c for h, c in zip(self.levels_m, self._caps))


@dataclass(frozen=True)
class LevelNoise:
    r"""Level measurement noise, a pure function of (seed, sample index, tank).

    The sensor of tank ``i`` reads at sample ``k``

    .. math::

        h^{meas}_{i,k} = \mathrm{clip}(h_{i,k} + \sigma e_{i,k},\ 0,\ H_i), \qquad
        e_{\cdot,k} = \mathrm{normal}(\mathrm{SeedSequence}([seed, k]))

    (e ~ N(0, 1), one draw per tank in tank order; clipped to the sensor's range, the tank
    height H_i). Nothing is kept between samples, so the in-process simulator and the plant
    node (which may be restarted) give the same numbers for the same seed. ``sigma_m = 0``:
    the sensors read the true levels exactly.
    """

    sigma_m: float = 0.0
    seed: int = 0

    def __post_init__(self):
        if not (math.isfinite(self.sigma_m) and self.sigma_m >= 0.0):
            raise ValueError(f'noise sigma must be finite and >= 0 m, got {self.sigma_m}')
        if int(self.seed) != self.seed or self.seed < 0:
            raise ValueError(f'noise seed must be an integer >= 0, got {self.seed!r}')

    def errors_m(self, k: int, n_tanks: int) -> List[float]:
        """sigma e_{i,k} for tanks 1..n [m] (zeros without noise)."""
        if self.sigma_m == 0.0:
            return [0.0] * n_tanks
        import numpy as np  # only a noisy run needs it
        draws = np.random.default_rng([int(self.seed), int(k)]).standard_normal(n_tanks)
        return [self.sigma_m * float(e) for e in draws]

    def measure(self, levels_m: Sequence[float], heights_m: Sequence[float], k: int
                ) -> List[float]:
        """The sensors' readings of ``levels_m`` at sample ``k`` [m]."""
        if self.sigma_m == 0.0:
            return list(levels_m)
        return [min(max(h + e, 0.0), top) for h, e, top
                in zip(levels_m, self.errors_m(k, len(levels_m)), heights_m)]
