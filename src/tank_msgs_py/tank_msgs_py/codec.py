"""Packing, unpacking and validation of the contract's messages, as plain lists of floats.

Every ``unpack_*`` / ``parse_*`` function checks what a node receives and raises
:class:`InvalidMessage` with a reason a person can act on: a NaN or inf, a negative flow, a
flow above the line's maximum, a wrong array length, an unknown structure, a tank or flow
index outside the line. Nodes log the reason and ignore the message, so bad input never
changes their state. Pure Python (no rclpy): the ROS shell is in the ``ros_*`` modules.
The operator commands (cmd/*), the command log and the fallback announcement are
tank_msgs_py.command_codec's; the checks both use (``check_*``, :func:`finite_values`) are here.
"""
from __future__ import annotations

from dataclasses import dataclass
import json
import math
from typing import List, NamedTuple, Optional, Sequence, Tuple

from tank_msgs_py import contract
from tank_msgs_py.conditions import Conditions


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


class DemandMsg(NamedTuple):
    """A station's demand message (contract.DEMAND_FIELDS order: ``tuple(msg)`` is its values)."""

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


def finite_values(values: Sequence[float], what: str) -> List[float]:
    """``values`` as floats, or InvalidMessage naming ``what`` and the first NaN or inf."""
    out = []
    for j, v in enumerate(values):
        v = float(v)
        if not math.isfinite(v):
            raise InvalidMessage(f'{what}: element {j} is {v}, not a finite number')
        out.append(v)
    return out


def check_length(values: Sequence[float], expected: int, what: str) -> None:
    """InvalidMessage unless ``values`` has ``expected`` elements."""
    if len(values) != expected:
        raise InvalidMessage(f'{what}: expected {expected} values, got {len(values)}')


def _stamp(t_s: float, what: str) -> float:
    if t_s < 0:
        raise InvalidMessage(f'{what}: negative sample stamp {t_s} s')
    return t_s


def check_flow(q: float, limits: LineLimits, what: str, noun: str = 'flow') -> float:
    """``q`` [kg/min] if in 0..q_max, else InvalidMessage naming it (``noun``)."""
    if q < 0:
        raise InvalidMessage(f'{what}: negative {noun} {q} kg/min')
    if q > limits.q_max_kg_min:
        raise InvalidMessage(f'{what}: {noun} {q} kg/min above the maximum '
                             f'{limits.q_max_kg_min} kg/min')
    return q


def check_index(x: float, low: int, high: int, what: str, noun: str) -> int:
    """``x`` as an int if it is a whole number in ``low..high``, else InvalidMessage."""
    if x != int(x) or not low <= x <= high:
        raise InvalidMessage(f'{what}: {noun} {x:g} outside {low}..{high}')
    return int(x)


def check_level_setpoint(h: float, tank: int, limits: LineLimits, what: str) -> float:
    """``h`` [m] if strictly inside tank ``tank``'s 0..H, else InvalidMessage."""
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
    """The true levels topic's values: stamp and h_1..h_N [m]."""
    return [float(t_s)] + [float(h) for h in levels]


def pack_readings(t_s: float, readings: Sequence[float],
                  qualities: Optional[Sequence[int]] = None) -> List[float]:
    """The levels topic's values: stamp, readings [m] and their qualities (contract.READING_*).

    A NaN reading is bad whatever ``qualities`` says (None: good unless NaN).
    """
    values = [float(h) for h in readings]
    if qualities is None:
        qualities = [contract.READING_GOOD] * len(values)
    marks = [float(contract.READING_BAD if math.isnan(h) else q)
             for h, q in zip(values, qualities)]
    return [float(t_s)] + values + marks


def unpack_levels(data: Sequence[float], limits: LineLimits) -> Tuple[float, List[float]]:
    """The levels topic: (stamp, readings h_1..h_N [m]) with NaN for every bad reading.

    A bad *reading* (quality bad, NaN, or outside the sensor's range 0..H) is that tank's
    reading lost, not a bad message: the other tanks' readings stand (the controllers
    handle a lost reading, tank_plant.level_observer). A bad *message* (a wrong length, a
    NaN or negative stamp, an unknown quality code) raises InvalidMessage. Both layouts are
    taken: ``[t_s, h1..hN, quality1..qualityN]`` and, by hand, ``[t_s, h1..hN]``.
    """
    what = contract.LEVELS
    n = limits.n_tanks
    if len(data) not in (n + 1, 2 * n + 1):
        raise InvalidMessage(f'{what}: expected {2 * n + 1} values (t_s, {n} readings, {n} '
                             f'qualities) or {n + 1}, got {len(data)}')
    t_s = finite_values(data[:1], what)[0]
    readings = [float(h) for h in data[1:n + 1]]
    qualities = [contract.READING_GOOD] * n
    if len(data) == 2 * n + 1:
        qualities = []
        for q in data[n + 1:]:
            if not math.isfinite(q):
                raise InvalidMessage(f'{what}: reading quality {q} is not a number 0..2')
            qualities.append(check_index(q, 0, contract.READING_BAD, what, 'reading quality'))
    out = []
    for h, q, top in zip(readings, qualities, limits.heights_m):
        usable = q != contract.READING_BAD and math.isfinite(h) and 0.0 <= h <= top
        out.append(h if usable else math.nan)
    return _stamp(t_s, what), out


def unpack_true_levels(data: Sequence[float], limits: LineLimits
                       ) -> Tuple[float, List[float]]:
    """The true levels (plant only): stamp and h_1..h_N [m], every one in 0..H."""
    what = contract.TRUE_LEVELS
    check_length(data, limits.n_tanks + 1, what)
    values = finite_values(data, what)
    for i, (h, top) in enumerate(zip(values[1:], limits.heights_m), start=1):
        if not 0.0 <= h <= top:
            raise InvalidMessage(f'{what}: level {h} m of tank {i} outside 0..{top} m')
    return _stamp(values[0], what), values[1:]


def pack_flows(t_s: float, flows: Sequence[float]) -> List[float]:
    return [float(t_s)] + [float(q) for q in flows]


def unpack_flows(data: Sequence[float], limits: LineLimits,
                 what: str = contract.APPLIED_FLOWS) -> Tuple[float, List[float]]:
    check_length(data, limits.n_tanks + 2, what)
    values = finite_values(data, what)
    flows = [check_flow(q, limits, what) for q in values[1:]]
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
    t_min = finite_values([event['t_min']], what)[0] if isinstance(event['t_min'], (int, float)) \
        else None
    if t_min is None or t_min < 0:
        raise InvalidMessage(f"{what}: bad time {event['t_min']!r}")
    tank = event['tank']
    if isinstance(tank, bool) or not isinstance(tank, int):
        raise InvalidMessage(f'{what}: tank {tank!r} is not an integer')
    return {'t_min': t_min, 'tank': check_index(tank, 1, limits.n_tanks, what, 'tank'),
            'kind': event['kind']}


# --- supervisor ----------------------------------------------------------------------

def pack_conditions(t_s: float, structure: str, tpm_setpoint: float,
                    flow_maxima: Sequence[float], level_setpoints: Sequence[float]
                    ) -> List[float]:
    return ([float(t_s), structure_code(structure), float(tpm_setpoint)]
            + [float(q) for q in flow_maxima] + [float(h) for h in level_setpoints])


def unpack_conditions(data: Sequence[float], limits: LineLimits
                      ) -> Tuple[float, Conditions]:
    """(t_s, the conditions) of a conditions message (tank_msgs_py.conditions)."""
    what = contract.CONDITIONS
    n = limits.n_tanks
    check_length(data, 2 * n + 4, what)
    values = finite_values(data, what)
    code = check_index(values[1], 0, len(contract.Structure) - 1, what, 'structure code')
    tpm = check_flow(values[2], limits, what)
    maxima = tuple(check_flow(q, limits, what) for q in values[3:n + 4])
    setpoints = tuple(check_level_setpoint(h, i, limits, what)
                      for i, h in enumerate(values[n + 4:], start=1))
    return _stamp(values[0], what), Conditions(maxima, tpm, setpoints,
                                               contract.Structure.from_code(code))


@dataclass(frozen=True)
class DisturbancesMsg:
    t_s: float
    flow_maxima: Tuple[float, ...]
    leaks_kg_min: Tuple[float, ...]
    #: Per tank: (mode name in contract.SENSOR_MODES, value [m]); () keeps the faults in force.
    sensor_faults: Tuple[Tuple[str, float], ...] = ()


def pack_disturbances(t_s: float, flow_maxima: Sequence[float], leaks_kg_min: Sequence[float],
                      sensor_faults: Sequence[Tuple[str, float]]) -> List[float]:
    """The plant-only disturbances' values (contract.disturbances_fields)."""
    return ([float(t_s)] + [float(q) for q in flow_maxima] + [float(x) for x in leaks_kg_min]
            + [float(contract.SENSOR_MODES.index(m)) for m, _v in sensor_faults]
            + [float(v) for _m, v in sensor_faults])


def unpack_disturbances(data: Sequence[float], limits: LineLimits) -> DisturbancesMsg:
    """The plant-only disturbances: true flow maxima q_0..q_N and leaks l_1..l_N [kg/min],
    and each level transmitter's fault (mode, value [m])."""
    what = contract.DISTURBANCES
    n = limits.n_tanks
    check_length(data, 4 * n + 2, what)
    values = finite_values(data, what)
    maxima = tuple(check_flow(q, limits, what) for q in values[1:n + 2])
    leaks = tuple(check_flow(x, limits, what) for x in values[n + 2:2 * n + 2])
    modes = [check_index(c, 0, len(contract.SENSOR_MODES) - 1, what, 'sensor mode code')
             for c in values[2 * n + 2:3 * n + 2]]
    faults = tuple(check_sensor_fault(contract.SENSOR_MODES[m], v, i, limits, what)
                   for i, (m, v) in enumerate(zip(modes, values[3 * n + 2:]), start=1))
    return DisturbancesMsg(_stamp(values[0], what), maxima, leaks, faults)


def check_sensor_fault(mode: str, value: float, tank: int, limits: LineLimits, what: str
                       ) -> Tuple[str, float]:
    """(mode, value) of a transmitter fault of ``tank``: a stuck reading in the sensor's
    range 0..H, a spike within +-H; the value of the other modes is 0."""
    top = limits.heights_m[tank - 1]
    if mode == contract.SENSOR_STUCK and not 0.0 <= value <= top:
        raise InvalidMessage(f'{what}: stuck reading {value} m of tank {tank} outside '
                             f'0..{top} m')
    if mode == contract.SENSOR_SPIKE and not -top <= value <= top:
        raise InvalidMessage(f'{what}: spike {value} m of tank {tank} outside '
                             f'-{top}..{top} m')
    return mode, (value if mode in contract.SENSOR_VALUED_MODES else 0.0)


# --- stations and mpc ----------------------------------------------------------------

def pack_demand(t_s: float, outlet_demand: float, inlet_demand: float, outlet_offer: float,
                v: float, p_term: float, i_term: float) -> List[float]:
    return [float(x) for x in (t_s, outlet_demand, inlet_demand, outlet_offer, v, p_term,
                               i_term)]


def unpack_demand(data: Sequence[float], limits: LineLimits, tank: int) -> DemandMsg:
    what = contract.tank_topic(tank)
    check_length(data, len(contract.DEMAND_FIELDS), what)
    values = finite_values(data, what)
    for q in values[1:4]:
        check_flow(q, limits, what)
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
    values = finite_values(data, what)
    first = check_index(values[1], 0, limits.n_tanks, what, 'first flow index')
    flows = values[2:]
    if first + len(flows) > limits.n_tanks + 1:
        raise InvalidMessage(f'{what}: {len(flows)} flows from index {first} exceed q0..'
                             f'q{limits.n_tanks}')
    return _stamp(values[0], what), first, [check_flow(q, limits, what) for q in flows]


def pack_receipt(t_s: float, first_index: int, n_flows: int) -> List[float]:
    """A setpoint receipt's values (contract.RECEIPT_FIELDS)."""
    return [float(t_s), float(first_index), float(n_flows)]


def unpack_receipt(data: Sequence[float], limits: LineLimits) -> Tuple[float, int, int]:
    """(t_s, first flow index, number of flows) of a setpoint receipt."""
    what = contract.SETPOINT_RECEIPTS
    if len(data) != len(contract.RECEIPT_FIELDS):
        raise InvalidMessage(f"{what}: expected [{', '.join(contract.RECEIPT_FIELDS)}], got "
                             f'{len(data)} values')
    values = finite_values(data, what)
    first = check_index(values[1], 0, limits.n_tanks, what, 'first flow index')
    count = check_index(values[2], 1, limits.n_tanks + 1 - first, what, 'number of flows')
    return _stamp(values[0], what), first, count


def pack_pace(dt_s: float, speed: float) -> List[float]:
    """The plant's pace (contract.PACE_FIELDS); ``speed`` contract.LOCKSTEP_SPEED: lockstep."""
    return [float(dt_s), float(speed)]


def unpack_pace(data: Sequence[float]) -> Tuple[float, float]:
    """(dt_s, speed) of the plant's pace; speed 0 is lockstep."""
    what = contract.PACE
    if len(data) != len(contract.PACE_FIELDS):
        raise InvalidMessage(f"{what}: expected [{', '.join(contract.PACE_FIELDS)}], got "
                             f'{len(data)} values')
    dt_s, speed = finite_values(data, what)
    if dt_s <= 0:
        raise InvalidMessage(f'{what}: sample period {dt_s:g} s is not positive')
    if speed < 0:
        raise InvalidMessage(f'{what}: negative speed {speed:g}')
    return dt_s, speed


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
