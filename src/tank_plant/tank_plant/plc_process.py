r"""The tank line as a PLC runs it: on the PLC's own clock, with a watchdog (pure, no asyncua).

The PLC simulator (tank_plant.plc_server) is a thin OPC UA shell around :class:`PlcProcess`;
everything it decides per scan is here, so the tests drive it with a wall clock they choose.

Time
    The PLC's clock is the wall clock (monotonic seconds, passed in by the caller) scaled by
    ``speed``: ``SimTime`` [s] advances by ``speed x`` the wall time elapsed. With
    ``wait_for_client`` SimTime stays at its start value until the first accepted setpoint
    write (a line that starts with its controller, not before it).

Integration
    :meth:`PlcProcess.advance_to` integrates the line exactly (tank_plant.model.TankLine,
    piecewise-constant flows) from the last time to now with the setpoints in force, split at
    every scenario event's time (``t_min x 60`` s of SimTime) and at the watchdog's trip time,
    so an event and the safe state act at their exact SimTime, whatever the scan period.
    Only the physical events of a scenario play here (``flow_max``, ``leak``, ``sensor``:
    scenario.PLANT_KINDS); setpoints and structures are the controllers' business.

Writes
    :meth:`PlcProcess.write_items` (an OPC UA Write's values, in order) checks each value
    once: NaN, inf, a non-number, below ``q_min`` or above ``q_max`` [kg/min], or an unknown
    flow index is refused with a reason and its kind (:class:`WriteResult`; the OPC UA shell
    maps the kind to a status code) and changes nothing. A write with an accepted value first
    advances to the write's time (the old setpoints act up to it); one of refused values only
    changes nothing at all. :meth:`PlcProcess.write_setpoints` is the same for a mapping.
    A value between a plugged flow's maximum and ``q_max`` is accepted: the valve passes what
    it can (TankLine.clip_flows) and the delivered flow shows it.

Watchdog and safe state
    More than ``watchdog_s`` wall seconds with no accepted write puts the PLC in mode
    ``'safe'``: every setpoint becomes its safe value (``safe_flows_kg_min``). The default,
    every flow 0 kg/min (every valve closed), stops the line: the levels hold where they are,
    so no tank overflows or runs dry, whatever the controller was doing when it went quiet (a
    leak still drains its tank: a hole is not a valve). The PLC stays ``'safe'`` until the
    next accepted write, which sets the written flows (the others keep their safe values).
    The watchdog is a wall-clock one because it guards the communication, not the process.
    On a fresh start the PLC runs (``'run'``) at the initial flows and the watchdog arms at
    the first accepted write; restored from a saved state (:meth:`restore`) it starts
    ``'safe'``, as a rebooted PLC does not bring its outputs back by itself.

Readings
    A tank's reading is its transmitter's (tank_plant.sensors, with the level noise): a lost
    transmitter reads NaN with quality ``'bad'``; frozen, stuck and spiking transmitters read
    as good numbers (the transmitter does not know). The readings' sample index is the scan
    index (one per :meth:`advance_to` that moved SimTime), so a spike lasts one scan.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

from tank_msgs_py.contract import SENSOR_LOST
from tank_plant.model import LevelNoise, LineParams, TankLine
from tank_plant.scenario import Disturbances, PLANT_KINDS, Scenario

RUN, SAFE = 'run', 'safe'
GOOD, BAD = 'good', 'bad'
#: Version of :meth:`PlcProcess.state`'s layout (a state file of another layout is refused).
STATE_VERSION = 1
#: Two times closer than this are one [s] (an event due "now" fires now).
_TIME_EPS_S = 1e-9


#: A write's kinds of result: taken; not a number at all (a string, a Boolean, None); a
#: number that is no setpoint (NaN, inf, outside q_min..q_max); no such flow.
ACCEPTED, WRONG_TYPE, OUT_OF_RANGE, UNKNOWN_FLOW = (
    'accepted', 'wrong type', 'out of range', 'unknown flow')


@dataclass(frozen=True)
class WriteResult:
    """One flow's write: its kind (ACCEPTED, or why not) and the reason ('' when accepted)."""

    kind: str
    reason: str = ''

    @property
    def accepted(self) -> bool:
        return self.kind == ACCEPTED


@dataclass(frozen=True)
class PlcSnapshot:
    """What the PLC shows after a scan (the address space's values, and the truth for tests).

    ``levels_m`` are the readings [m] (NaN: lost) with ``quality`` 'good' or 'bad' per tank;
    ``delivered_kg_min`` the mean flows the valves passed over the last integration interval
    (TankLine.step's applied flows).
    """

    sim_time_s: float
    mode: str
    levels_m: List[float]
    quality: List[str]
    setpoints_kg_min: List[float]
    delivered_kg_min: List[float]
    true_levels_m: List[float]


def _flows(values: Optional[Sequence[float]], params: LineParams, default: List[float],
           what: str) -> List[float]:
    out = list(default) if values is None else [float(v) for v in values]
    if len(out) != params.n_flows:
        raise ValueError(f'{what}: need {params.n_flows} flows, got {len(out)}')
    for q in out:
        if not (math.isfinite(q) and params.q_min_kg_min <= q <= params.q_max_kg_min):
            raise ValueError(f'{what}: {q} outside {params.q_min_kg_min}..'
                             f'{params.q_max_kg_min} kg/min')
    return out


class PlcProcess:
    """The tank line on the PLC's clock, with setpoint writes and a watchdog (module doc)."""

    def __init__(self, params: LineParams, scenario: Optional[Scenario] = None,
                 speed: float = 1.0, watchdog_s: float = 3.0,
                 safe_flows_kg_min: Optional[Sequence[float]] = None,
                 levels_m: Optional[Sequence[float]] = None,
                 flows_kg_min: Optional[Sequence[float]] = None,
                 noise: Optional[LevelNoise] = None, wait_for_client: bool = False,
                 start_wall_s: float = 0.0):
        """A fresh PLC at ``start_wall_s`` (monotonic wall seconds), SimTime 0, mode 'run'.

        ``speed``: simulated seconds per wall second; ``watchdog_s`` [wall s];
        ``safe_flows_kg_min`` q_0..q_N in the safe state (default 0: every valve closed);
        ``levels_m`` the initial levels [m] (default nominal); ``flows_kg_min`` the initial
        setpoints (default the nominal flows).
        """
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError(f'speed must be finite and positive, got {speed}')
        if not (math.isfinite(watchdog_s) and watchdog_s > 0):
            raise ValueError(f'watchdog_s must be finite and positive, got {watchdog_s} s')
        self.params = params
        self.speed = float(speed)
        self.watchdog_s = float(watchdog_s)
        self.safe_flows_kg_min = _flows(safe_flows_kg_min, params, [0.0] * params.n_flows,
                                        'safe flows')
        self.setpoints_kg_min = _flows(flows_kg_min, params, params.nominal_flows(),
                                       'initial flows')
        self.noise = noise if noise is not None else LevelNoise()
        self.wait_for_client = bool(wait_for_client)
        self.line = TankLine(params, levels_m)
        self.events = tuple(e for e in (scenario.events if scenario else ())
                            if e.kind in PLANT_KINDS)
        self._disturbances = Disturbances.nominal(params)
        self._fired = 0
        self.sim_time_s = 0.0
        self.mode = RUN
        self._wall_s = float(start_wall_s)
        self._last_write_wall_s: Optional[float] = None
        self._client_seen = False
        self._scan = 0
        self.delivered_kg_min = self.line.clip_flows(self.setpoints_kg_min)
        self._fire_due()

    # -- time ---------------------------------------------------------------------------

    @property
    def _held(self) -> bool:
        """SimTime waits for the first client write (wait_for_client)."""
        return self.wait_for_client and not self._client_seen

    def _trip_wall_s(self) -> Optional[float]:
        """The wall time the watchdog trips at (None: not armed, or already safe)."""
        if self.mode == SAFE or self._last_write_wall_s is None:
            return None
        return self._last_write_wall_s + self.watchdog_s

    def advance_to(self, wall_s: float) -> None:
        """Integrate from the last time to ``wall_s`` [monotonic s] (module docstring).

        A time earlier than the last one changes nothing (the clock is monotonic).
        """
        wall_s = float(wall_s)
        if not wall_s > self._wall_s:
            return
        trip = self._trip_wall_s()
        if trip is not None and trip < wall_s:
            # Exactly at the trip time the old setpoints stop and the safe ones start.
            self._advance_wall(trip)
            self._enter_safe()
        self._advance_wall(wall_s)

    def _advance_wall(self, wall_s: float) -> None:
        if wall_s <= self._wall_s:
            return
        elapsed = wall_s - self._wall_s
        self._wall_s = wall_s
        if self._held:
            return
        self._integrate_to(self.sim_time_s + self.speed * elapsed)

    def _integrate_to(self, target_s: float) -> None:
        """Step the line to SimTime ``target_s``, firing each event at its exact time."""
        start_s = self.sim_time_s
        flow_kg = [0.0] * self.params.n_flows
        while self.sim_time_s < target_s - _TIME_EPS_S:
            next_event_s = (self.events[self._fired].t_min * 60.0
                            if self._fired < len(self.events) else math.inf)
            end_s = min(target_s, next_event_s)
            if end_s > self.sim_time_s + _TIME_EPS_S:
                dt_s = end_s - self.sim_time_s
                step = self.line.step(self.setpoints_kg_min, dt_s / 60.0)
                flow_kg = [acc + q * dt_s for acc, q in zip(flow_kg, step.applied_flows_kg_min)]
            self.sim_time_s = end_s
            self._fire_due()
        self.sim_time_s = max(self.sim_time_s, target_s)
        span_s = self.sim_time_s - start_s
        if span_s > 0:
            self._scan += 1
            self.delivered_kg_min = [acc / span_s for acc in flow_kg]

    def _fire_due(self) -> None:
        changed = False
        while self._fired < len(self.events) and \
                self.events[self._fired].t_min * 60.0 <= self.sim_time_s + _TIME_EPS_S:
            self._disturbances = self._disturbances.apply(self.events[self._fired])
            self._fired += 1
            changed = True
        if changed:
            d = self._disturbances
            self.line.set_disturbances(d.flow_maxima, d.leaks_kg_min, d.sensor_faults)

    # -- writes and the watchdog ----------------------------------------------------------

    def _enter_safe(self) -> None:
        self.mode = SAFE
        self.setpoints_kg_min = list(self.safe_flows_kg_min)

    def check(self, index, value) -> WriteResult:
        """Whether flow ``index`` may be set to ``value`` [kg/min] (nothing changes here)."""
        n = self.params.n_flows
        if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < n:
            return WriteResult(UNKNOWN_FLOW, f'unknown flow index {index!r} (flows 0..{n - 1})')
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return WriteResult(WRONG_TYPE, f'flow {index}: not a number: {value!r}')
        value = float(value)
        if math.isnan(value):
            return WriteResult(OUT_OF_RANGE, f'flow {index}: NaN is not a setpoint')
        if math.isinf(value):
            return WriteResult(OUT_OF_RANGE, f'flow {index}: {value} is not a setpoint')
        q_min, q_max = self.params.q_min_kg_min, self.params.q_max_kg_min
        if not q_min <= value <= q_max:
            return WriteResult(OUT_OF_RANGE, f'flow {index}: {value} kg/min outside '
                                             f'{q_min}..{q_max} kg/min')
        return WriteResult(ACCEPTED)

    def write_setpoints(self, setpoints: Mapping, wall_s: float) -> Dict[object, WriteResult]:
        """Set flows ``{index: kg/min}`` at ``wall_s``: :meth:`write_items` of its items.

        Any accepted value resets the watchdog and leaves the safe state (and starts a held
        SimTime); a write of refused values only changes nothing.
        """
        return dict(zip(setpoints, self.write_items(list(setpoints.items()), wall_s)))

    def write_items(self, items: Sequence[Tuple[object, object]], wall_s: float
                    ) -> List[WriteResult]:
        """Set flows from ``(index, kg/min)`` pairs at ``wall_s`` (an OPC UA Write's values,
        in its order: of two for one flow the later accepted one counts), each checked once.

        Only a write with an accepted value advances the PLC (to ``wall_s``) and takes them:
        one of refused values changes nothing at all.
        """
        results = [self.check(index, value) for index, value in items]
        accepted = {index: float(value) for (index, value), r in zip(items, results)
                    if r.accepted}
        if accepted:
            self.advance_to(wall_s)
            wall_s = max(float(wall_s), self._wall_s)
            self._last_write_wall_s = wall_s
            self._client_seen = True
            self.mode = RUN
            for index, value in accepted.items():
                self.setpoints_kg_min[index] = value
        return results

    # -- what the PLC shows ---------------------------------------------------------------

    def snapshot(self) -> PlcSnapshot:
        """The values of this scan (readings with their quality, flows, mode, SimTime)."""
        line = self.line
        readings = line.measured_levels(self.noise, self._scan)
        quality = [BAD if f.mode == SENSOR_LOST or math.isnan(r) else GOOD
                   for f, r in zip(line.transmitters.faults, readings)]
        return PlcSnapshot(self.sim_time_s, self.mode, readings, quality,
                           list(self.setpoints_kg_min), list(self.delivered_kg_min),
                           list(line.levels_m))

    # -- a state file ---------------------------------------------------------------------

    def state(self) -> dict:
        """The physical state as JSON-able data: levels, SimTime, transmitters, fired events,
        setpoints (what ``--state FILE`` keeps across a restart)."""
        return {'version': STATE_VERSION, 'n_tanks': self.params.n_tanks,
                'sim_time_s': self.sim_time_s, 'line': self.line.state(),
                'fired_events': self._fired, 'scan': self._scan,
                'setpoints_kg_min': list(self.setpoints_kg_min),
                'delivered_kg_min': list(self.delivered_kg_min)}

    def restore(self, state: dict, wall_s: float) -> None:
        """Continue from :meth:`state` at wall time ``wall_s``, in mode 'safe' until a write.

        ValueError for a state of another line or layout (the PLC refuses to start on it).
        """
        if not isinstance(state, dict) or state.get('version') != STATE_VERSION:
            raise ValueError(f'not a PLC state of version {STATE_VERSION}')
        if state.get('n_tanks') != self.params.n_tanks:
            raise ValueError(f'a saved state of {state.get("n_tanks")} tanks, the PLC has '
                             f'{self.params.n_tanks}')
        fired = int(state['fired_events'])
        if not 0 <= fired <= len(self.events):
            raise ValueError(f'{fired} fired events: the scenario has {len(self.events)}')
        self.line.restore(state['line'])
        self.sim_time_s = float(state['sim_time_s'])
        self._fired = fired
        self._disturbances = Disturbances.nominal(self.params).apply_all(self.events[:fired])
        self._scan = int(state['scan'])
        self.setpoints_kg_min = _flows(state['setpoints_kg_min'], self.params,
                                       self.params.nominal_flows(), 'saved setpoints')
        self.delivered_kg_min = [float(q) for q in state['delivered_kg_min']]
        self._wall_s = float(wall_s)
        self._last_write_wall_s = None
        self._client_seen = False
        self._enter_safe()
        self._fire_due()
