"""Scenarios as data: timed events that change the line's operating conditions.

A scenario file is YAML::

    name: q3_plug
    description: Plug in pipe 3 (report figures 14, 16, 17).
    duration_min: 300          # optional, the default run length
    events:
      - {t_min: 10, kind: flow_max, target: 3, value: 3500}

Event kinds and their target:

==================  ==============================  ======================================
kind                target                          value
==================  ==============================  ======================================
``flow_max``        flow index 0..N (q_0..q_N)      maximum of that flow [kg/min] (a plug)
``tpm_setpoint``    none                            throughput setpoint q_0 [kg/min]
``level_setpoint``  tank 1..N                       level setpoint [m]
``structure``       none                            name of the control structure to use
==================  ==============================  ======================================

:class:`Conditions` is what the events change; :class:`ScenarioPlayer` fires the events of a
scenario at the first sample at or after their time. Loading checks every entry and refuses a
malformed file with a :class:`ScenarioError` that names the file and the entry.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
import math
import os
from pathlib import Path
from typing import List, Optional, Sequence, Tuple, Union

from ament_index_python.packages import get_package_share_directory, PackageNotFoundError
import yaml

from tank_msgs_py.contract import Structure
from tank_plant.model import LineParams

FLOW_MAX = 'flow_max'
TPM_SETPOINT = 'tpm_setpoint'
LEVEL_SETPOINT = 'level_setpoint'
STRUCTURE = 'structure'
EVENT_KINDS = (FLOW_MAX, TPM_SETPOINT, LEVEL_SETPOINT, STRUCTURE)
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


@dataclass(frozen=True)
class Scenario:
    name: str
    events: Tuple[Event, ...]
    description: str = ''
    duration_min: Optional[float] = None
    source: str = ''


@dataclass(frozen=True)
class Conditions:
    """Operating conditions set from outside the control loop (operator or scenario)."""

    flow_maxima: Tuple[float, ...]       # q_0..q_N maxima [kg/min]
    tpm_setpoint: float                  # throughput setpoint [kg/min]
    level_setpoints: Tuple[float, ...]   # h_1..h_N setpoints [m]
    structure: Optional[str] = None      # control structure asked for, None: unchanged

    @classmethod
    def nominal(cls, params: LineParams, structure: Optional[str] = None) -> 'Conditions':
        return cls(tuple(params.default_flow_maxima()), params.q_nominal_kg_min,
                   tuple(params.nominal_levels()), structure)

    @property
    def capacity_kg_min(self) -> float:
        """The line's capacity: the smallest flow maximum and the TPM setpoint."""
        return min(min(self.flow_maxima), self.tpm_setpoint)

    def apply(self, event: Event) -> 'Conditions':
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
        return replace(self, structure=str(event.value))


def _number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScenarioError(f'{where}: value must be a finite number, got {value!r}')
    return float(value)


def parse_event(entry, params: LineParams, where: str) -> Event:
    """Check one entry of ``events`` against the line and return it as an :class:`Event`."""
    if not isinstance(entry, dict):
        raise ScenarioError(f'{where}: an event is a mapping with t_min, kind, target, value')
    unknown = set(entry) - {'t_min', 'kind', 'target', 'value'}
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
    if kind == STRUCTURE:
        if not isinstance(value, str) or not value:
            raise ScenarioError(f'{where}: a structure event needs a structure name as value')
        try:
            return Event(float(t_min), kind, None, Structure.parse(value))
        except ValueError as exc:
            raise ScenarioError(f'{where}: {exc}') from None
    number = _number(value, where)
    if kind == FLOW_MAX:
        if isinstance(target, bool) or not isinstance(target, int) \
                or not 0 <= target <= params.n_tanks:
            raise ScenarioError(f'{where}: flow index {target!r} outside 0..{params.n_tanks}')
        if not params.q_min_kg_min <= number <= params.q_max_kg_min:
            raise ScenarioError(f'{where}: flow maximum {number} outside '
                                f'{params.q_min_kg_min}..{params.q_max_kg_min} kg/min')
    elif kind == TPM_SETPOINT:
        if not params.q_min_kg_min <= number <= params.q_max_kg_min:
            raise ScenarioError(f'{where}: TPM setpoint {number} outside '
                                f'{params.q_min_kg_min}..{params.q_max_kg_min} kg/min')
        target = None
    else:
        if isinstance(target, bool) or not isinstance(target, int) \
                or not 1 <= target <= params.n_tanks:
            raise ScenarioError(f'{where}: tank {target!r} outside 1..{params.n_tanks}')
        top = params.heights_m[target - 1]
        if not 0.0 < number < top:
            raise ScenarioError(f'{where}: level setpoint {number} outside 0..{top} m')
    return Event(float(t_min), kind, target, number)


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
    unknown = set(data) - {'name', 'description', 'duration_min', 'events'}
    if unknown:
        raise ScenarioError(f'{source}: unknown field(s) {sorted(unknown)} (expected name, '
                            f'description, duration_min, events)')
    events = [parse_event(entry, params, f'{source}: event {k} ({entry!r})')
              for k, entry in enumerate(data['events'])]
    duration = data.get('duration_min')
    if duration is not None:
        duration = _number(duration, f'{source}: duration_min')
        if duration <= 0:
            raise ScenarioError(f'{source}: duration_min must be positive')
    name = str(data.get('name') or Path(source).stem)
    events.sort(key=lambda e: e.t_min)  # stable: same-time events keep file order
    return Scenario(name, tuple(events), str(data.get('description', '')), duration, source)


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
