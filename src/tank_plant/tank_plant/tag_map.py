"""The tag map: which OPC UA node of a PLC carries each signal of the line (pure, no asyncua).

A YAML file (config/plc_tags.yaml is the PLC simulator's, the default; docs/plant_io.md)::

    namespace: urn:tank-line:plc
    sim_time: s=TankLine.SimTime
    tanks: {level: s=TankLine.Tank{i}.Level, true_level: ...}
    flows: {setpoint: s=TankLine.Flow{j}.Setpoint, delivered: s=TankLine.Flow{j}.Delivered}
    status: {mode: ..., watchdog_s: ..., speed: ..., tank_count: ...}

A node is a NodeId string, ``s=NAME`` or ``i=NUMBER`` in ``namespace`` (whose index the
client looks up on the server: indexes are the server's to give) or a full ``ns=K;...``.
Per tank (``{i}`` = 1..N) and per flow (``{j}`` = 0..N): a template or an explicit list, so
a PLC with irregular names is mapped too. ``true_level`` and ``status`` are optional.
:func:`load_tag_map` refuses a malformed map with a :class:`TagMapError` naming the entry.
"""
from __future__ import annotations

from dataclasses import dataclass
import os
from pathlib import Path
import re
from typing import Dict, Optional, Sequence, Tuple

import yaml

#: The default map's file name in tank_plant's config (share/tank_plant/config).
DEFAULT_TAG_MAP = 'plc_tags.yaml'
STATUS_KEYS = ('mode', 'watchdog_s', 'speed', 'tank_count')
_NODE_ID = re.compile(r'^(ns=\d+;)?(i=\d+|s=.+|g=[0-9a-fA-F-]{36}|b=.+)$')


class TagMapError(ValueError):
    """A tag map that cannot be used."""


@dataclass(frozen=True)
class Tags:
    """The NodeId strings of one line of ``n_tanks`` tanks (``ns=K;`` resolved)."""

    sim_time: str
    levels: Tuple[str, ...]
    true_levels: Optional[Tuple[str, ...]]
    setpoints: Tuple[str, ...]
    delivered: Tuple[str, ...]
    #: Of STATUS_KEYS, the ones mapped.
    status: Dict[str, str]


@dataclass(frozen=True)
class TagMap:
    """A parsed tag map (templates kept: :meth:`for_line` expands them for N tanks)."""

    namespace: Optional[str]
    sim_time: str
    level: object
    true_level: object
    setpoint: object
    delivered: object
    status: Dict[str, str]
    source: str = '<tag map>'

    def for_line(self, n_tanks: int, namespace_index: Optional[int]) -> Tags:
        """The NodeIds for ``n_tanks`` tanks, with ``namespace_index`` for ``namespace``."""
        def node(text: str, where: str) -> str:
            if not _NODE_ID.match(text):
                raise TagMapError(f'{self.source}: {where}: {text!r} is not a NodeId '
                                  f'(s=NAME, i=NUMBER, or ns=K;...)')
            if text.startswith('ns='):
                return text
            if namespace_index is None:
                raise TagMapError(f'{self.source}: {where}: {text!r} needs the map\'s '
                                  f'namespace')
            return f'ns={namespace_index};{text}'

        def each(entry, key: str, first: int, count: int) -> Tuple[str, ...]:
            if isinstance(entry, str):
                try:
                    return tuple(node(entry.format(i=k, j=k), f'{key} [{k}]')
                                 for k in range(first, first + count))
                except (KeyError, IndexError, ValueError) as exc:
                    if isinstance(exc, TagMapError):
                        raise
                    raise TagMapError(f'{self.source}: {key}: {entry!r}: a template takes '
                                      f'{{i}} (tanks) or {{j}} (flows) only') from None
            if len(entry) != count:
                raise TagMapError(f'{self.source}: {key}: {len(entry)} NodeIds for a line '
                                  f'that needs {count}')
            return tuple(node(str(x), f'{key} [{k}]') for k, x in enumerate(entry, first))

        return Tags(node(self.sim_time, 'sim_time'),
                    each(self.level, 'tanks.level', 1, n_tanks),
                    None if self.true_level is None
                    else each(self.true_level, 'tanks.true_level', 1, n_tanks),
                    each(self.setpoint, 'flows.setpoint', 0, n_tanks + 1),
                    each(self.delivered, 'flows.delivered', 0, n_tanks + 1),
                    {k: node(v, f'status.{k}') for k, v in self.status.items()})


def parse_tag_map(data, source: str = '<tag map>') -> TagMap:
    """A :class:`TagMap` from the YAML's data; every entry checked (templates and lists)."""
    if not isinstance(data, dict):
        raise TagMapError(f'{source}: a tag map is a mapping, got {type(data).__name__}')
    unknown = set(data) - {'namespace', 'sim_time', 'tanks', 'flows', 'status'}
    if unknown:
        raise TagMapError(f'{source}: unknown keys {sorted(unknown)}')

    def section(name: str, required: Sequence[str], optional: Sequence[str] = ()) -> dict:
        value = data.get(name) or {}
        if not isinstance(value, dict):
            raise TagMapError(f'{source}: {name} must be a mapping')
        extra = set(value) - set(required) - set(optional)
        missing = [k for k in required if k not in value]
        if extra or missing:
            raise TagMapError(f'{source}: {name}: ' + '; '.join(
                ([f'unknown {sorted(extra)}'] if extra else [])
                + ([f'missing {missing}'] if missing else [])))
        for key, entry in value.items():
            ok = isinstance(entry, str) or (isinstance(entry, list) and all(
                isinstance(x, (str, int)) for x in entry))
            if not ok:
                raise TagMapError(f'{source}: {name}.{key}: a NodeId template or a list of '
                                  f'NodeIds, got {entry!r}')
        return value

    if not isinstance(data.get('sim_time'), str):
        raise TagMapError(f'{source}: sim_time: a NodeId string is needed')
    namespace = data.get('namespace')
    if namespace is not None and not isinstance(namespace, str):
        raise TagMapError(f'{source}: namespace must be a URI string')
    tanks = section('tanks', ('level',), ('true_level',))
    flows = section('flows', ('setpoint', 'delivered'))
    status = section('status', (), STATUS_KEYS)
    if any(not isinstance(v, str) for v in status.values()):
        raise TagMapError(f'{source}: status entries are single NodeIds')
    tag_map = TagMap(namespace, data['sim_time'], tanks['level'], tanks.get('true_level'),
                     flows['setpoint'], flows['delivered'], dict(status), source)
    # Expanding it (with a placeholder namespace index) finds every malformed NodeId now,
    # for the line its lists are made for (templates: any; a line of one tank).
    lists = [(key, len(entry) - first) for key, entry, first in (
        ('tanks.level', tanks['level'], 0), ('tanks.true_level', tanks.get('true_level'), 0),
        ('flows.setpoint', flows['setpoint'], 1), ('flows.delivered', flows['delivered'], 1))
        if isinstance(entry, list)]
    if len({n for _key, n in lists}) > 1:
        raise TagMapError(f'{source}: the lists are for different lines: ' + ', '.join(
            f'{key} for {n} tanks' for key, n in lists))
    tag_map.for_line(lists[0][1] if lists else 1, 0)
    return tag_map


def default_tag_map_path() -> Path:
    """config/plc_tags.yaml of the installed tank_plant (the source tree's beside it)."""
    try:
        from ament_index_python.packages import get_package_share_directory
        path = Path(get_package_share_directory('tank_plant')) / 'config' / DEFAULT_TAG_MAP
        if path.exists():
            return path
    except (ImportError, LookupError, ValueError):
        pass
    return Path(__file__).resolve().parent.parent / 'config' / DEFAULT_TAG_MAP


def load_tag_map(path: str = '') -> TagMap:
    """The tag map in ``path`` ('' : the PLC simulator's default)."""
    where = Path(path) if path else default_tag_map_path()
    try:
        data = yaml.safe_load(where.read_text())
    except OSError as exc:
        raise TagMapError(f'{where}: cannot read the tag map: {exc.strerror}') from None
    except yaml.YAMLError as exc:
        raise TagMapError(f'{where}: not YAML: {exc}') from None
    return parse_tag_map(data, os.fspath(where))
