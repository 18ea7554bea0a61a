"""Packing, unpacking and validation of the contract's messages, as plain lists of floats.

Every ``unpack_*`` / ``parse_*`` function checks what a node receives and raises
:class:`InvalidMessage` with a reason a person can act on: a NaN or inf, a negative flow, a
flow above the line's maximum, a wrong array length, an unknown structure, a tank or flow
index outside the line. Nodes log the reason and ignore the message, so bad input never
changes their state. Pure Python (no rclpy): the ROS shell is in the ``ros_*`` modules.
"""
from __future__ import annotations

from dataclasses import dataclass
import json
import math
import re
from typing import List, Sequence, Tuple

from tank_msgs_py import contract


class InvalidMessage(ValueError):
    """A received value that breaks the contract (the reason is the message)."""


@dataclass(frozen=True)
class LineLimits:
    """What validation needs to know of the line."""

    n_tanks: int
    q_max_kg_min: float
    heights_m: Tuple[float, ...]

    @classmethod
    def of(cls, params) -> 'LineLimits':
        """The limits of a line described by ``params`` (e.g. tank_plant.model.LineParams)."""
        return cls(params.n_tanks, params.q_max_kg_min, tuple(params.heights_m))


@dataclass(frozen=True)
class ConditionsMsg:
    t_s: float
    structure: str
    tpm_setpoint: float
    flow_maxima: Tuple[float, ...]
    level_setpoints: Tuple[float, ...]


@dataclass(frozen=True)
class DemandMsg:
    t_s: float
    outlet_demand: float
    inlet_demand: float
    outlet_offer: float
    v: float
    p_term: float
    i_term: float


def stamp_key(t_s: float) -> int:
    """Integer key of a sample stamp (microseconds), robust to float formatting."""
    return int(round(t_s * 1e6))


def _finite(values: Sequence[float], what: str) -> List[float]:
    out = []
    for j, v in enumerate(values):
        v = float(v)
        if not math.isfinite(v):
            raise InvalidMessage(f'{what}: element {j} is {v}, not a finite number')
        out.append(v)
    return out


def _length(values: Sequence[float], expected: int, what: str) -> None:
    if len(values) != expected:
        raise InvalidMessage(f'{what}: expected {expected} values, got {len(values)}')


def _stamp(t_s: float, what: str) -> float:
    if t_s < 0:
        raise InvalidMessage(f'{what}: negative sample stamp {t_s} s')
    return t_s


def _flow(q: float, limits: LineLimits, what: str) -> float:
    if q < 0:
        raise InvalidMessage(f'{what}: negative flow {q} kg/min')
    if q > limits.q_max_kg_min:
        raise InvalidMessage(f'{what}: flow {q} kg/min above the maximum '
                             f'{limits.q_max_kg_min} kg/min')
    return q


def _index(x: float, low: int, high: int, what: str, noun: str) -> int:
    if x != int(x) or not low <= x <= high:
        raise InvalidMessage(f'{what}: {noun} {x:g} outside {low}..{high}')
    return int(x)


def _level_setpoint(h: float, tank: int, limits: LineLimits, what: str) -> float:
    top = limits.heights_m[tank - 1]
    if not 0.0 < h < top:
        raise InvalidMessage(f'{what}: level setpoint {h} m of tank {tank} outside 0..{top} m')
    return h


def structure_code(name: str) -> float:
    return float(parse_structure(name).code)


def parse_structure(name: str) -> contract.Structure:
    """The structure called ``name``, or InvalidMessage naming the choices."""
    try:
        return contract.Structure.parse(name)
    except ValueError as exc:
        raise InvalidMessage(str(exc)) from None


# --- plant streams -------------------------------------------------------------------

def pack_levels(t_s: float, levels: Sequence[float]) -> List[float]:
    return [float(t_s)] + [float(h) for h in levels]


def unpack_levels(data: Sequence[float], limits: LineLimits,
                  what: str = contract.LEVELS) -> Tuple[float, List[float]]:
    """Levels (or, ``what`` = TRUE_LEVELS, the true levels): stamp and h_1..h_N [m]."""
    _length(data, limits.n_tanks + 1, what)
    values = _finite(data, what)
    for i, (h, top) in enumerate(zip(values[1:], limits.heights_m), start=1):
        if not 0.0 <= h <= top:
            raise InvalidMessage(f'{what}: level {h} m of tank {i} outside 0..{top} m')
    return _stamp(values[0], what), values[1:]


def pack_flows(t_s: float, flows: Sequence[float]) -> List[float]:
    return [float(t_s)] + [float(q) for q in flows]


def unpack_flows(data: Sequence[float], limits: LineLimits,
                 what: str = contract.APPLIED_FLOWS) -> Tuple[float, List[float]]:
    _length(data, limits.n_tanks + 2, what)
    values = _finite(data, what)
    flows = [_flow(q, limits, what) for q in values[1:]]
    return _stamp(values[0], what), flows


def pack_event(t_min: float, tank: int, kind: str) -> str:
    """A plant event as the JSON text of the events topic."""
    return json.dumps({'t_min': float(t_min), 'tank': int(tank), 'kind': str(kind)})


def unpack_event(text: str, limits: LineLimits) -> dict:
    """``{'t_min', 'tank', 'kind'}`` from the events topic's JSON text (validated)."""
    what = contract.EVENTS
    try:
        event = json.loads(text)
    except (TypeError, ValueError) as exc:
        raise InvalidMessage(f'{what}: not JSON: {exc}') from None
    if not isinstance(event, dict) or set(event) != {'t_min', 'tank', 'kind'}:
        raise InvalidMessage(f'{what}: expected {{"t_min", "tank", "kind"}}, got {text!r}')
    if event['kind'] not in contract.PLANT_EVENT_KINDS:
        raise InvalidMessage(f"{what}: unknown kind {event['kind']!r}")
    t_min = _finite([event['t_min']], what)[0] if isinstance(event['t_min'], (int, float)) \
        else None
    if t_min is None or t_min < 0:
        raise InvalidMessage(f"{what}: bad time {event['t_min']!r}")
    tank = event['tank']
    if isinstance(tank, bool) or not isinstance(tank, int):
        raise InvalidMessage(f'{what}: tank {tank!r} is not an integer')
    return {'t_min': t_min, 'tank': _index(tank, 1, limits.n_tanks, what, 'tank'),
            'kind': event['kind']}


# --- supervisor ----------------------------------------------------------------------

def pack_conditions(t_s: float, structure: str, tpm_setpoint: float,
                    flow_maxima: Sequence[float], level_setpoints: Sequence[float]
                    ) -> List[float]:
    return ([float(t_s), structure_code(structure), float(tpm_setpoint)]
            + [float(q) for q in flow_maxima] + [float(h) for h in level_setpoints])


def unpack_conditions(data: Sequence[float], limits: LineLimits) -> ConditionsMsg:
    what = contract.CONDITIONS
    n = limits.n_tanks
    _length(data, 2 * n + 4, what)
    values = _finite(data, what)
    code = _index(values[1], 0, len(contract.Structure) - 1, what, 'structure code')
    tpm = _flow(values[2], limits, what)
    maxima = tuple(_flow(q, limits, what) for q in values[3:n + 4])
    setpoints = tuple(_level_setpoint(h, i, limits, what)
                      for i, h in enumerate(values[n + 4:], start=1))
    return ConditionsMsg(_stamp(values[0], what), contract.Structure.from_code(code), tpm,
                         maxima, setpoints)


@dataclass(frozen=True)
class DisturbancesMsg:
    t_s: float
    flow_maxima: Tuple[float, ...]
    leaks_kg_min: Tuple[float, ...]


def pack_disturbances(t_s: float, flow_maxima: Sequence[float],
                      leaks_kg_min: Sequence[float]) -> List[float]:
    return [float(t_s)] + [float(q) for q in flow_maxima] + [float(x) for x in leaks_kg_min]


def unpack_disturbances(data: Sequence[float], limits: LineLimits) -> DisturbancesMsg:
    """The plant-only disturbances: true flow maxima q_0..q_N and leaks l_1..l_N [kg/min]."""
    what = contract.DISTURBANCES
    n = limits.n_tanks
    _length(data, 2 * n + 2, what)
    values = _finite(data, what)
    maxima = tuple(_flow(q, limits, what) for q in values[1:n + 2])
    leaks = tuple(_flow(x, limits, what) for x in values[n + 2:])
    return DisturbancesMsg(_stamp(values[0], what), maxima, leaks)


# --- stations and mpc ----------------------------------------------------------------

def pack_demand(t_s: float, outlet_demand: float, inlet_demand: float, outlet_offer: float,
                v: float, p_term: float, i_term: float) -> List[float]:
    return [float(x) for x in (t_s, outlet_demand, inlet_demand, outlet_offer, v, p_term,
                               i_term)]


def unpack_demand(data: Sequence[float], limits: LineLimits, tank: int) -> DemandMsg:
    what = contract.tank_topic(tank)
    _length(data, len(contract.DEMAND_FIELDS), what)
    values = _finite(data, what)
    for q in values[1:4]:
        _flow(q, limits, what)
    return DemandMsg(_stamp(values[0], what), *values[1:])


def pack_mpc_estimate(t_s: float, levels_m: Sequence[float],
                      disturbances_kg_min: Sequence[float], level_variance_m2: Sequence[float],
                      disturbance_variance: Sequence[float], innovation_m: Sequence[float],
                      flow_bounds_kg_min: Sequence[float]) -> List[float]:
    """The estimate topic's values, in contract.mpc_estimate_fields order."""
    values = [float(t_s)]
    for part in (levels_m, disturbances_kg_min, level_variance_m2, disturbance_variance,
                 innovation_m, flow_bounds_kg_min):
        values += [float(x) for x in part]
    return values


def pack_setpoints(t_s: float, first_index: int, flows: Sequence[float]) -> List[float]:
    return [float(t_s), float(first_index)] + [float(q) for q in flows]


def unpack_setpoints(data: Sequence[float], limits: LineLimits
                     ) -> Tuple[float, int, List[float]]:
    what = contract.FLOW_SETPOINTS
    if len(data) < 3:
        raise InvalidMessage(f'{what}: expected [t_s, first_flow_index, q...], '
                             f'got {len(data)} values')
    values = _finite(data, what)
    first = _index(values[1], 0, limits.n_tanks, what, 'first flow index')
    flows = values[2:]
    if first + len(flows) > limits.n_tanks + 1:
        raise InvalidMessage(f'{what}: {len(flows)} flows from index {first} exceed q0..'
                             f'q{limits.n_tanks}')
    return _stamp(values[0], what), first, [_flow(q, limits, what) for q in flows]


def pack_receipt(t_s: float, first_index: int, n_flows: int) -> List[float]:
    """A setpoint receipt's values (contract.RECEIPT_FIELDS)."""
    return [float(t_s), float(first_index), float(n_flows)]


def unpack_receipt(data: Sequence[float], limits: LineLimits) -> Tuple[float, int, int]:
    """(t_s, first flow index, number of flows) of a setpoint receipt."""
    what = contract.SETPOINT_RECEIPTS
    if len(data) != len(contract.RECEIPT_FIELDS):
        raise InvalidMessage(f"{what}: expected [{', '.join(contract.RECEIPT_FIELDS)}], got "
                             f'{len(data)} values')
    values = _finite(data, what)
    first = _index(values[1], 0, limits.n_tanks, what, 'first flow index')
    count = _index(values[2], 1, limits.n_tanks + 1 - first, what, 'number of flows')
    return _stamp(values[0], what), first, count


def received_from_label(name: str) -> str:
    """The layout label of a receipt naming the setpoints' publisher."""
    return contract.RECEIVED_FROM_LABEL_PREFIX + name


def received_from(labels: Sequence[str]) -> str:
    """The setpoints' publisher a receipt names among its layout labels ('' if none)."""
    return _labelled(labels, contract.RECEIVED_FROM_LABEL_PREFIX)


def publisher_label(name: str) -> str:
    """The layout label that names a message's publisher (contract.PUBLISHER_LABEL_PREFIX)."""
    return contract.PUBLISHER_LABEL_PREFIX + name


def publisher_of(labels: Sequence[str]) -> str:
    """The publisher named among a message's layout labels ('' if none: e.g. topic pub)."""
    return _labelled(labels, contract.PUBLISHER_LABEL_PREFIX)


def _labelled(labels: Sequence[str], prefix: str) -> str:
    for label in labels:
        if label.startswith(prefix):
            return label[len(prefix):]
    return ''


# --- commands ------------------------------------------------------------------------

_NODE_NAME = re.compile(r'[A-Za-z][A-Za-z0-9_]{0,254}')


def parse_cmd_drive(name: str) -> str:
    """The node a drive command names (a valid ROS node name)."""
    if not isinstance(name, str) or _NODE_NAME.fullmatch(name) is None:
        raise InvalidMessage(f'{contract.CMD_DRIVE}: {name!r} is not a node name')
    return name


def parse_cmd_flow_max(data: Sequence[float], limits: LineLimits
                       ) -> Tuple[int, float, bool]:
    """(flow index, maximum, measured) of ``[index, maximum]`` or ``[index, maximum, 0|1]``."""
    what = contract.CMD_FLOW_MAX
    if len(data) not in (2, 3):
        raise InvalidMessage(f'{what}: expected [flow_index, maximum] or [flow_index, '
                             f'maximum, measured], got {len(data)} values')
    values = _finite(data, what)
    index = _index(values[0], 0, limits.n_tanks, what, 'flow index')
    measured = True
    if len(values) == 3:
        if values[2] not in (0.0, 1.0):
            raise InvalidMessage(f'{what}: measured must be 1 or 0, got {values[2]:g}')
        measured = values[2] == 1.0
    return index, _flow(values[1], limits, what), measured


def parse_cmd_leak(data: Sequence[float], limits: LineLimits) -> Tuple[int, float]:
    """(tank, leak [kg/min]) of ``[tank, leak]``."""
    what = contract.CMD_LEAK
    _length(data, 2, what)
    values = _finite(data, what)
    tank = _index(values[0], 1, limits.n_tanks, what, 'tank')
    return tank, _flow(values[1], limits, what)


def parse_cmd_tpm_setpoint(value: float, limits: LineLimits) -> float:
    what = contract.CMD_TPM_SETPOINT
    return _flow(_finite([value], what)[0], limits, what)


def parse_cmd_level_setpoint(data: Sequence[float], limits: LineLimits) -> Tuple[int, float]:
    what = contract.CMD_LEVEL_SETPOINT
    _length(data, 2, what)
    values = _finite(data, what)
    tank = _index(values[0], 1, limits.n_tanks, what, 'tank')
    return tank, _level_setpoint(values[1], tank, limits, what)
