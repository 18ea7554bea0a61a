"""Scenarios as data: timed events that change the line's operating conditions.

A scenario file is YAML::

    name: q3_plug
    description: Plug in pipe 3 (report figures 14, 16, 17).
    duration_min: 300          # optional, the default run length
    noise_m: 0.01              # optional: level measurement noise sigma [m] (default 0)
    seed: 1                    # optional: the noise's seed (default 0)
    model_area_m2: 55.2655     # optional: the area the controllers tune and model with
    events:
      - {t_min: 10, kind: flow_max, target: 3, value: 3500}
      - {t_min: 10, kind: flow_max, target: 3, value: 3500, measured: false}

Event kinds and their target:

==================  ==============================  ======================================
kind                target                          value
==================  ==============================  ======================================
``flow_max``        flow index 0..N (q_0..q_N)      maximum of that flow [kg/min] (a plug)
``leak``            tank 1..N                       unmeasured outflow of the tank [kg/min]
``tpm_setpoint``    none                            throughput setpoint q_0 [kg/min]
``level_setpoint``  tank 1..N                       level setpoint [m]
``structure``       none                            name of the control structure to use
``sensor``          tank 1..N                       with ``mode``: the level transmitter's
                                                    fault (tank_plant.sensors): ``ok``,
                                                    ``lost``, ``frozen``, ``stuck`` (reads
                                                    ``value`` m) or ``spike`` (one reading
                                                    off by ``value`` m)
==================  ==============================  ======================================

Measured and unmeasured disturbances (docs/design.md §3): a ``flow_max`` event is **measured** by
default (``measured: true``, the report's case: the operator knows the plug and sets the
manual setpoint), so it changes both what the plant can pass and the conditions the
controllers read. With ``measured: false`` it reaches the plant alone: the controllers see it
only through the levels and the valve feedback (the applied flows). A leak is always
unmeasured, and so is a sensor fault (the controllers must find it in the readings; its
first faulty reading is the next sample's, tank_plant.sensors). :class:`Conditions` is what
the controllers are told (operator's knowledge), :class:`Disturbances` what the plant does
(the truth); :class:`ScenarioPlayer` fires the events of a scenario at the first sample at or
after their time. Loading checks every entry
and refuses a malformed file with a :class:`ScenarioError` that names the file and the entry.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
import math
import os
from pathlib import Path
from typing import List, Optional, Sequence, Tuple, Union

from ament_index_python.packages import get_package_share_directory, PackageNotFoundError
import yaml

from tank_msgs_py import codec, command_codec
from tank_msgs_py.conditions import (Conditions, FLOW_MAX, LEVEL_SETPOINT, STRUCTURE,
                                     TPM_SETPOINT)
from tank_msgs_py.contract import SENSOR_MODES, SENSOR_VALUED_MODES, Structure
from tank_plant.model import LineParams
from tank_plant.sensors import NO_FAULT, SensorFault

LEAK = 'leak'
SENSOR = 'sensor'
EVENT_KINDS = (FLOW_MAX, LEAK, TPM_SETPOINT, LEVEL_SETPOINT, STRUCTURE, SENSOR)
#: Kinds that change the plant (Disturbances); the rest change only the conditions.
PLANT_KINDS = (FLOW_MAX, LEAK, SENSOR)
#: Kinds the controllers are never told of.
UNMEASURED_KINDS = (LEAK, SENSOR)
#: Events closer than this to a sample time fire at that sample [min].
TIME_TOLERANCE_MIN = 1e-9


class ScenarioError(ValueError):
    """A scenario file or entry that cannot be used."""


@dataclass(frozen=True)
class Event:
    t_min: float
    kind: str
    target: Optional[int] = None
    value: Union[float, str] = 0.0
    #: Whether the controllers are told (conditions); a leak or a sensor fault never is.
    measured: bool = True
    #: A sensor event's mode (contract.SENSOR_MODES); None for the other kinds.
    mode: Optional[str] = None

    @property
    def known_to_controllers(self) -> bool:
        """Whether the event changes the conditions the controllers read."""
        return self.kind not in UNMEASURED_KINDS and (self.kind != FLOW_MAX or self.measured)


@dataclass(frozen=True)
class Scenario:
    name: str
    events: Tuple[Event, ...]
    description: str = ''
    duration_min: Optional[float] = None
    source: str = ''
    #: Level measurement noise sigma [m] and its seed (tank_plant.model.LevelNoise).
    noise_m: float = 0.0
    seed: int = 0
    #: Area the controllers tune and model with [m^2] (None: the plant's own).
    model_area_m2: Optional[float] = None

    def unmeasured(self) -> 'Scenario':
        """The same scenario with every plug (flow_max event) unmeasured."""
        return replace(self, events=tuple(replace(e, measured=False) if e.kind == FLOW_MAX
                                          else e for e in self.events))

    def with_options(self, unmeasured: bool = False, noise_m: Optional[float] = None,
                     seed: Optional[int] = None, model_area_m2: Optional[float] = None
                     ) -> 'Scenario':
        """The scenario with command-line overrides (None: the scenario's own value)."""
        out = self.unmeasured() if unmeasured else self
        options = {name: value for name, value in (('noise_m', noise_m), ('seed', seed),
                                                   ('model_area_m2', model_area_m2))
                   if value is not None}
        out = replace(out, **options)
        _check_options(out.noise_m, out.seed, out.model_area_m2, out.source or out.name)
        return out

    @property
    def has_unmeasured(self) -> bool:
        """Whether an event reaches the plant without the controllers being told."""
        return any(e.kind in PLANT_KINDS and not e.known_to_controllers for e in self.events)


def _check_options(noise_m, seed, model_area_m2, where: str) -> None:
    if isinstance(noise_m, bool) or not isinstance(noise_m, (int, float)) \
            or not math.isfinite(noise_m) or noise_m < 0:
        raise ScenarioError(f'{where}: noise_m must be a finite number >= 0 m, got {noise_m!r}')
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError(f'{where}: seed must be an integer >= 0, got {seed!r}')
    if model_area_m2 is not None and (
            isinstance(model_area_m2, bool) or not isinstance(model_area_m2, (int, float))
            or not math.isfinite(model_area_m2) or model_area_m2 <= 0):
        raise ScenarioError(f'{where}: model_area_m2 must be a positive number of m^2, got '
                            f'{model_area_m2!r}')


@dataclass(frozen=True)
class Disturbances:
    """What the plant alone knows: the flow maxima its valves can pass, the leaks and the
    level transmitters' faults.

    Measured plugs are here and in the :class:`Conditions`; unmeasured plugs, leaks and
    sensor faults only here (the plant applies them, no controller reads them).
    """

    flow_maxima: Tuple[float, ...]       # q_0..q_N maxima the valves can pass [kg/min]
    leaks_kg_min: Tuple[float, ...]      # unmeasured outflow of tanks 1..N [kg/min]
    #: Tanks 1..N's transmitter faults (tank_plant.sensors); () means none.
    sensor_faults: Tuple[SensorFault, ...] = ()

    def __post_init__(self):
        if not self.sensor_faults:
            object.__setattr__(self, 'sensor_faults', (NO_FAULT,) * len(self.leaks_kg_min))

    @classmethod
    def nominal(cls, params: LineParams) -> 'Disturbances':
        return cls(tuple(params.default_flow_maxima()), (0.0,) * params.n_tanks)

    def apply(self, event: Event) -> 'Disturbances':
        """The disturbances after ``event`` (events of other kinds change nothing)."""
        if event.kind == FLOW_MAX:
            maxima = list(self.flow_maxima)
            maxima[event.target] = float(event.value)
            return replace(self, flow_maxima=tuple(maxima))
        if event.kind == LEAK:
            leaks = list(self.leaks_kg_min)
            leaks[event.target - 1] = float(event.value)
            return replace(self, leaks_kg_min=tuple(leaks))
        if event.kind == SENSOR:
            faults = list(self.sensor_faults)
            faults[event.target - 1] = SensorFault(event.mode, float(event.value))
            return replace(self, sensor_faults=tuple(faults))
        return self

    def apply_all(self, events: Sequence[Event]) -> 'Disturbances':
        out = self
        for event in events:
            out = out.apply(event)
        return out


def _number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScenarioError(f'{where}: value must be a finite number, got {value!r}')
    return float(value)


def parse_event(entry, params: LineParams, where: str) -> Event:
    """Check one entry of ``events`` against the line and return it as an :class:`Event`."""
    if not isinstance(entry, dict):
        raise ScenarioError(f'{where}: an event is a mapping with t_min, kind, target, value')
    unknown = set(entry) - {'t_min', 'kind', 'target', 'value', 'measured', 'mode'}
    if unknown:
        raise ScenarioError(f'{where}: unknown field(s) {sorted(unknown)}')
    kind = entry.get('kind')
    if kind not in EVENT_KINDS:
        raise ScenarioError(f'{where}: unknown kind {kind!r}, expected one of {EVENT_KINDS}')
    t_min = entry.get('t_min')
    if isinstance(t_min, bool) or not isinstance(t_min, (int, float)) or not math.isfinite(t_min):
        raise ScenarioError(f'{where}: t_min must be a number of minutes, got {t_min!r}')
    if t_min < 0:
        raise ScenarioError(f'{where}: negative time t_min = {t_min}')
    target = entry.get('target')
    value = entry.get('value')
    measured = entry.get('measured', True)
    if 'measured' in entry and kind != FLOW_MAX:
        raise ScenarioError(f'{where}: only a flow_max event takes measured (a {kind} event is '
                            f'{"never" if kind in UNMEASURED_KINDS else "always"} measured)')
    if not isinstance(measured, bool):
        raise ScenarioError(f'{where}: measured must be true or false, got {measured!r}')
    if 'mode' in entry and kind != SENSOR:
        raise ScenarioError(f'{where}: only a sensor event takes a mode')
    if kind == SENSOR:
        return _sensor_event(float(t_min), target, entry.get('mode'), entry, params, where)
    if kind == STRUCTURE:
        if not isinstance(value, str) or not value:
            raise ScenarioError(f'{where}: a structure event needs a structure name as value')
        try:
            return Event(float(t_min), kind, None, Structure.parse(value))
        except ValueError as exc:
            raise ScenarioError(f'{where}: {exc}') from None
    number = _number(value, where)
    if kind != TPM_SETPOINT and (isinstance(target, bool) or not isinstance(target, int)):
        noun = 'flow index' if kind == FLOW_MAX else 'tank'
        raise ScenarioError(f'{where}: the target {noun} must be a whole number, got '
                            f'{target!r}')
    # The values' ranges are the command topics' (tank_msgs_py.codec): one check of an
    # event, from a scenario file or from the operator.
    limits = codec.LineLimits.of(params)
    if kind == FLOW_MAX:
        index, number, _ = _checked(command_codec.parse_cmd_flow_max, [target, number], limits,
                                    where)
        return Event(float(t_min), kind, index, number, measured)
    if kind == LEAK:
        target, number = _checked(command_codec.parse_cmd_leak, [target, number], limits, where)
    elif kind == TPM_SETPOINT:
        target, number = None, _checked(command_codec.parse_cmd_tpm_setpoint, number, limits,
                                        where)
    else:
        target, number = _checked(command_codec.parse_cmd_level_setpoint, [target, number],
                                  limits, where)
    return Event(float(t_min), kind, target, number)


def _checked(parse, data, limits: codec.LineLimits, where: str):
    """``parse(data, limits)`` (a command's check), its refusal as a ScenarioError."""
    try:
        return parse(data, limits)
    except codec.InvalidMessage as exc:
        reason = str(exc).split(': ', 1)[-1]      # without the command topic's name
        raise ScenarioError(f'{where}: {reason}') from None


def _sensor_event(t_min: float, target, mode, entry: dict, params: LineParams,
                  where: str) -> Event:
    if isinstance(target, bool) or not isinstance(target, int) \
            or not 1 <= target <= params.n_tanks:
        raise ScenarioError(f'{where}: tank {target!r} outside 1..{params.n_tanks}')
    if mode not in SENSOR_MODES:
        raise ScenarioError(f'{where}: a sensor event needs a mode, one of '
                            f'{", ".join(SENSOR_MODES)}; got {mode!r}')
    if mode not in SENSOR_VALUED_MODES:
        if 'value' in entry:
            raise ScenarioError(f'{where}: a {mode} sensor takes no value')
        return Event(t_min, SENSOR, target, 0.0, True, mode)
    value = _number(entry.get('value'), where)
    try:
        codec.check_sensor_fault(mode, value, target, codec.LineLimits.of(params), where)
    except codec.InvalidMessage as exc:
        raise ScenarioError(str(exc)) from None
    return Event(t_min, SENSOR, target, value, True, mode)


def scenario_dirs() -> List[Path]:
    """Where scenario names are looked up: $TANK_SCENARIO_PATH, then installed share dirs."""
    dirs = [Path(p) for p in os.environ.get('TANK_SCENARIO_PATH', '').split(os.pathsep) if p]
    try:
        dirs.append(Path(get_package_share_directory('tank_plant')) / 'scenarios')
    except (PackageNotFoundError, EnvironmentError):
        pass  # not installed in an ament prefix: the source checkout's directory below
    dirs.append(Path(__file__).resolve().parent.parent / 'scenarios')
    return dirs


def resolve_scenario(name_or_path: str) -> Path:
    path = Path(name_or_path)
    if path.suffix in ('.yaml', '.yml') or os.sep in name_or_path:
        if path.is_file():
            return path
        raise ScenarioError(f'{name_or_path}: no such scenario file')
    for directory in scenario_dirs():
        candidate = directory / f'{name_or_path}.yaml'
        if candidate.is_file():
            return candidate
    raise ScenarioError(f"unknown scenario '{name_or_path}' (available: "
                        f"{', '.join(available_scenarios()) or 'none'})")


def available_scenarios() -> List[str]:
    names = set()
    for directory in scenario_dirs():
        if directory.is_dir():
            names.update(p.stem for p in directory.glob('*.yaml'))
    return sorted(names)


def load_scenario(name_or_path: str, params: LineParams) -> Scenario:
    """Read and check a scenario by name or path, for the line ``params``."""
    path = resolve_scenario(name_or_path)
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ScenarioError(f'{path}: not valid YAML: {exc}') from None
    return parse_scenario(data, params, str(path))


def parse_scenario(data, params: LineParams, source: str = '<scenario>') -> Scenario:
    if not isinstance(data, dict) or not isinstance(data.get('events'), list):
        raise ScenarioError(f'{source}: a scenario is a mapping with a list of events')
    unknown = set(data) - {'name', 'description', 'duration_min', 'events', 'noise_m', 'seed',
                           'model_area_m2'}
    if unknown:
        raise ScenarioError(f'{source}: unknown field(s) {sorted(unknown)} (expected name, '
                            f'description, duration_min, noise_m, seed, model_area_m2, '
                            f'events)')
    noise_m, seed = data.get('noise_m', 0.0), data.get('seed', 0)
    model_area = data.get('model_area_m2')
    _check_options(noise_m, seed, model_area, source)
    events = [parse_event(entry, params, f'{source}: event {k} ({entry!r})')
              for k, entry in enumerate(data['events'])]
    duration = data.get('duration_min')
    if duration is not None:
        duration = _number(duration, f'{source}: duration_min')
        if duration <= 0:
            raise ScenarioError(f'{source}: duration_min must be positive')
    name = str(data.get('name') or Path(source).stem)
    events.sort(key=lambda e: e.t_min)  # stable: same-time events keep file order
    return Scenario(name, tuple(events), str(data.get('description', '')), duration, source,
                    float(noise_m), int(seed),
                    None if model_area is None else float(model_area))


@dataclass
class ScenarioPlayer:
    """Fires a scenario's events at the first sample time at or after theirs."""

    scenario: Scenario
    _next: int = field(default=0, init=False)

    def due(self, t_min: float) -> List[Event]:
        events = self.scenario.events
        fired = []
        while self._next < len(events) and events[self._next].t_min <= t_min + TIME_TOLERANCE_MIN:
            fired.append(events[self._next])
            self._next += 1
        return fired

    def advance(self, conditions: Conditions, t_min: float) -> Tuple[Conditions, List[Event]]:
        """Conditions in force at ``t_min`` and the events that fired to get there."""
        fired = self.due(t_min)
        for event in fired:
            conditions = conditions.apply(event)
        return conditions, fired

    @property
    def fired(self) -> int:
        """How many of the scenario's events have fired."""
        return self._next

    def skip(self, fired: int) -> None:
        """Continue a player that had fired ``fired`` events (a restarted supervisor)."""
        if not 0 <= fired <= len(self.scenario.events):
            raise ValueError(f'{fired} fired events: the scenario has '
                             f'{len(self.scenario.events)}')
        self._next = fired

    @property
    def first_event_min(self) -> Optional[float]:
        return self.scenario.events[0].t_min if self.scenario.events else None


def sample_times(duration_min: float, dt_min: float) -> Sequence[float]:
    """Sample times 0, dt, ..., computed as k*dt so that every consumer gets the same floats."""
    steps = int(round(duration_min / dt_min))
    return [k * dt_min for k in range(steps + 1)]
