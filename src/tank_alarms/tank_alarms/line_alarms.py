"""The alarms of a whole line, sample by sample (pure, no rclpy).

:class:`LineAlarms` holds one :class:`~tank_alarms.machine.Alarm` per row of the alarm table
and place (every tank's level alarms, the line's, one per node seen) and is fed what the alarm
node receives; the in-process simulator (tank_sim.closed_loop) feeds it the same, so
``simulate.py`` and a lockstep run annunciate the same alarms at the same samples.

Per sample (:meth:`LineAlarms.sample`: the readings, the flows delivered over the last sample
and the conditions), for each tank:

* its reading's verdict and its level estimate: a :class:`~tank_plant.level_observer.TankObserver`
  on the tank's mass balance, the stations' own (the model's area: what the control system
  knows). ``transmitter_bad`` follows the verdict;
* while the reading is not trusted, the tank's reading alarms (HH/H/L/LL, deviation,
  predicted) are suppressed by design: their input is bad, and the transmitter alarm says so;
* otherwise the levels against the fractions of the height, ``|reading - setpoint|``, and the
  time to full or to empty at the net flow the valves deliver less the estimated unmeasured
  outflow, ``(height - h) / rate`` [min].

For the line, ``tpm_moved``: the bottleneck (the flow of lowest capacity, the TPM setpoint
standing for q0; the first of equals) is not where it was last announced. Between samples:
the line's health (:meth:`health`), the supervisor's verdicts on commands
(:meth:`command_verdict`) and its fallback from the MPC (:meth:`fallback`,
:func:`announced_fallback`). Operator commands: :meth:`command` (tank_alarms.commands). The
alarm node's heartbeat: :meth:`status`.
"""
from __future__ import annotations

import math
from typing import Dict, List, Optional, Sequence, Tuple

from tank_msgs_py import codec, command_codec, contract, redundancy
from tank_msgs_py.contract import CMD_ALARM, FALLBACK, LEVEL_NAMES, OK, SENSOR_OK, WARN
from tank_plant.level_observer import TankObserver
from tank_plant.model import LineParams

from tank_alarms.commands import (ACK, ALL, AlarmCommand, CommandRefused, IN_SERVICE,
                                  OUT_OF_SERVICE, parse_alarm_command, SHELVE, UNSHELVE)
from tank_alarms.machine import Alarm, REST_STATE
from tank_alarms.table import (ACKNOWLEDGEABLE, ALARM_TABLE, alarm_id, BY_KIND,
                               COMMAND_REFUSED, DEVIATION, DRY_PREDICTED, HIGH, LEVEL_H,
                               LEVEL_HH, LEVEL_L, LEVEL_LL, LINE, LOW, MEDIUM, MPC_FALLBACK,
                               NODE_LOST, NORMAL, OVERFLOW_PREDICTED, TANK, TPM_MOVED,
                               TRANSMITTER_BAD, UNACKNOWLEDGED)

_PRIORITY_ORDER = {HIGH: 0, MEDIUM: 1, LOW: 2}


def capacities(conditions) -> List[float]:
    """Each flow's capacity, q_0..q_N: its maximum (for q0 the TPM setpoint too)."""
    return ([min(conditions.flow_maxima[0], conditions.tpm_setpoint)]
            + list(conditions.flow_maxima[1:]))


def bottleneck(conditions) -> int:
    """The index j of the flow q_j of lowest capacity (the first of equals)."""
    each = capacities(conditions)
    return each.index(min(each))


def announced_fallback(text: str) -> Tuple[float, str]:
    """The stamp [s] (the sample it applies from) and the alarm text of the supervisor's
    fallback announcement on contract.FALLBACK; codec.InvalidMessage if it is none."""
    entry = command_codec.unpack_json(text, FALLBACK, command_codec.FALLBACK_KEYS)
    t_s = entry['t_s']
    if not (isinstance(t_s, (int, float)) and math.isfinite(t_s) and t_s >= 0):
        raise codec.InvalidMessage(f'{FALLBACK}: t_s {t_s!r} is not a stamp')
    return float(t_s), command_codec.fallback_text(entry['reason'], entry['structure'])


def tank_of_node(name: str) -> Optional[int]:
    """The tank a node's alarm concerns: station i's (and its standby's), else None."""
    return contract.station_tank(redundancy.primary_of(name))


class LineAlarms:
    """Every alarm of a line of ``params.n_tanks`` tanks sampled every ``dt_s`` seconds."""

    def __init__(self, params: LineParams, dt_s: float):
        self.params = params
        self.dt_s = float(dt_s)
        model = params.model_line()
        dt_min = self.dt_s / 60.0
        self.observers = [TankObserver(area, model.rho_kg_m3, height, dt_min,
                                       model.q_max_kg_min)
                          for area, height in zip(model.areas_m2, model.heights_m)]
        self._capacity_kg_per_m = [model.rho_kg_m3 * a for a in model.areas_m2]
        self._heights_m = list(model.heights_m)
        self.alarms: Dict[str, Alarm] = {}
        for row in ALARM_TABLE:
            if row.scope == TANK:
                for i in range(1, params.n_tanks + 1):
                    self._add(Alarm(row, i, i))
            elif row.scope == LINE:
                self._add(Alarm(row))
        #: The bottleneck last announced (None before the first sample).
        self.bottleneck: Optional[int] = None
        self._last_key: Optional[int] = None
        #: Event alarms that fired since the last sample: they clear at the next one.
        self._fired: List[str] = []
        self.last_t_s: Optional[float] = None
        #: The nodes seen up once (only those can be lost).
        self._seen_up: set = set()

    def _add(self, alarm: Alarm) -> Alarm:
        self.alarms[alarm.id] = alarm
        return alarm

    def _tank_alarm(self, kind: str, tank: int) -> Alarm:
        return self.alarms[alarm_id(kind, tank)]

    def _node_alarm(self, node: str) -> Alarm:
        """Node ``node``'s alarm, added when first heard of."""
        alarm = self.alarms.get(alarm_id(NODE_LOST, node))
        if alarm is None:
            alarm = self._add(Alarm(BY_KIND[NODE_LOST], node, tank_of_node(node)))
        return alarm

    # --- per sample -------------------------------------------------------------------

    def sample(self, t_s: float, readings_m: Sequence[float], applied_kg_min: Sequence[float],
               conditions) -> List[dict]:
        """Sample ``t_s``: the readings [m] (NaN: lost), q_0..q_N delivered over the last
        sample [kg/min] and the conditions; the alarms' state changes (events)."""
        key = int(round(t_s / self.dt_s))
        continuing = self._last_key is not None and key == self._last_key + 1
        self._last_key, self.last_t_s = key, t_s
        events: List[dict] = []
        for name in self._fired:
            events += self.alarms[name].update(t_s, False)
        self._fired = []
        for i in range(1, self.params.n_tanks + 1):
            events += self._tank(t_s, i, readings_m[i - 1], applied_kg_min[i - 1],
                                 applied_kg_min[i], conditions.level_setpoints[i - 1],
                                 continuing)
        events += self._tpm(t_s, conditions)
        return events

    def _tank(self, t_s, i, reading, inflow, outflow, setpoint, continuing) -> List[dict]:
        observer = self.observers[i - 1]
        if not continuing:
            observer.reset()
        seen = observer.update(reading, inflow, outflow, setpoint)
        height = self._heights_m[i - 1]
        events = self._tank_alarm(TRANSMITTER_BAD, i).update(
            t_s, seen.mode != SENSOR_OK, f'tank {i}: transmitter {seen.mode}')
        bad = not seen.trusted
        fraction = reading / height
        for kind in (LEVEL_HH, LEVEL_H, LEVEL_L, LEVEL_LL):
            limit = BY_KIND[kind].limit * height
            events += self._tank_alarm(kind, i).update(
                t_s, fraction, f'tank {i}: level {reading:.2f} m, '
                f'{"above" if kind in (LEVEL_HH, LEVEL_H) else "below"} {limit:g} m',
                suppressed=bad)
        deviation = abs(reading - setpoint)
        events += self._tank_alarm(DEVIATION, i).update(
            t_s, deviation, f'tank {i}: level {reading:.2f} m, {deviation:.2f} m from its '
            f'setpoint {setpoint:g} m', suppressed=bad)
        rate = (inflow - outflow - seen.disturbance_kg_min) / self._capacity_kg_per_m[i - 1]
        to_full = (height - seen.level_m) / rate if rate > 0.0 else None
        to_empty = seen.level_m / -rate if rate < 0.0 else None
        events += self._tank_alarm(OVERFLOW_PREDICTED, i).update(
            t_s, to_full, _predicted(i, 'full', to_full, rate), suppressed=bad)
        events += self._tank_alarm(DRY_PREDICTED, i).update(
            t_s, to_empty, _predicted(i, 'empty', to_empty, rate), suppressed=bad)
        return events

    def _tpm(self, t_s, conditions) -> List[dict]:
        where = bottleneck(conditions)
        if self.bottleneck is None:
            self.bottleneck = where
        alarm = self.alarms[TPM_MOVED]
        was = self.bottleneck
        events = alarm.update(t_s, where != was,
                              f'the TPM moved: the bottleneck is q{where} '
                              f'({capacities(conditions)[where]:g} kg/min), was q{was}')
        if alarm.active:
            self.bottleneck = where
        return events

    # --- between samples --------------------------------------------------------------

    def _stamp(self) -> float:
        return 0.0 if self.last_t_s is None else self.last_t_s

    def health(self, levels: Dict[str, int], messages: Optional[Dict[str, str]] = None,
               t_s: Optional[float] = None) -> List[dict]:
        """The line's health: ``{node: level}`` (contract.OK/WARN/ERROR/STALE, and why),
        stamped ``t_s`` (default: the last sample). A node is lost while in ERROR or STALE
        after it was once seen up: one not started yet is not lost."""
        t_s = self._stamp() if t_s is None else t_s
        events = []
        for name, level in sorted(levels.items()):
            up = level in (OK, WARN)
            if up:
                self._seen_up.add(name)
            alarm = self._node_alarm(name)
            why = (messages or {}).get(name) or LEVEL_NAMES[level]
            events += alarm.update(t_s, not up and name in self._seen_up,
                                   f'node {name} lost ({why})')
        return events

    def _pulse(self, kind: str, t_s: float, text: str) -> List[dict]:
        self._fired.append(kind)
        return self.alarms[kind].update(t_s, True, text)

    def command_verdict(self, topic: str, accepted: bool, text: str,
                        t_s: Optional[float] = None) -> List[dict]:
        """A verdict on the command log: a command the supervisor refused is an alarm (an
        event); the alarm node's own verdicts on alarm commands (``topic`` CMD_ALARM) are not."""
        if accepted or topic == CMD_ALARM:
            return []
        return self._pulse(COMMAND_REFUSED, self._stamp() if t_s is None else t_s,
                           f'command on {topic} refused: {text}')

    def fallback(self, text: str, t_s: Optional[float] = None) -> List[dict]:
        """The supervisor fell back from the MPC (an event)."""
        return self._pulse(MPC_FALLBACK, self._stamp() if t_s is None else t_s, text)

    # --- the operator -----------------------------------------------------------------

    def command(self, text: str, t_s: Optional[float] = None) -> List[dict]:
        """An operator's alarm command (tank_alarms.commands); its events, else
        CommandRefused with the reason (and nothing changed)."""
        t_s = self._stamp() if t_s is None else t_s
        command = parse_alarm_command(text)
        if command.alarm == ALL:
            targets = [a for a in self.alarms.values() if a.state in ACKNOWLEDGEABLE]
            if not targets:
                raise CommandRefused(f'{text!r}: no alarm waits for an acknowledgement')
            return [e for a in targets for e in a.acknowledge(t_s, command.by)]
        alarm = self.alarms.get(command.alarm)
        if alarm is None:
            raise CommandRefused(f'{text!r}: no alarm {command.alarm!r} on this line')
        try:
            return _apply(alarm, command, t_s)
        except ValueError as exc:
            raise CommandRefused(f'{text!r}: {exc}') from None

    def active(self) -> List[dict]:
        """Every alarm not normal, the most urgent first: the operator's alarm list."""
        listed = [a for a in self.alarms.values() if a.state != NORMAL]
        listed.sort(key=lambda a: (_PRIORITY_ORDER[a.row.priority], -(a.since_t_s or 0.0),
                                   a.id))
        return [{'id': a.id, 'kind': a.row.kind, 'tank': a.tank, 'priority': a.row.priority,
                 'state': a.state, 'since_t_min': (a.since_t_s or 0.0) / 60.0,
                 'text': a.text} for a in listed]

    def status(self) -> Tuple[int, str, dict]:
        """The alarm node's heartbeat: (level, message, values); WARN while a high-priority
        alarm waits for its acknowledgement."""
        listed = self.active()
        waiting = [a for a in listed if a['state'] == UNACKNOWLEDGED]
        values = {'listed': len(listed), 'unacknowledged': len(waiting),
                  'last_t_s': self.last_t_s}
        if any(a['priority'] == HIGH for a in waiting):
            return WARN, f'{len(waiting)} unacknowledged, a high one among them', values
        return OK, f'{len(listed)} listed, {len(waiting)} unacknowledged', values

    # --- checkpoint -------------------------------------------------------------------

    def state(self) -> dict:
        """The checkpoint, saved after every sample. It holds every alarm not at rest
        (REST_STATE; at 50 tanks all 455 were 107 kB of JSON) and every node's alarm (made
        when its node is first seen); restore() puts the others at rest."""
        node_lost = alarm_id(NODE_LOST, '')
        return {'alarms': {name: saved for name, a in self.alarms.items()
                           if (saved := a.state_dict()) != REST_STATE
                           or name.startswith(node_lost)},
                'observers': [o.state() for o in self.observers],
                'bottleneck': self.bottleneck, 'last_key': self._last_key,
                'last_t_s': self.last_t_s, 'fired': list(self._fired),
                'seen_up': sorted(self._seen_up)}

    def restore(self, saved: dict) -> None:
        for name, alarm_state in saved['alarms'].items():
            alarm = self.alarms.get(name)
            if alarm is None and name.startswith(alarm_id(NODE_LOST, '')):
                alarm = self._node_alarm(name.split(':', 1)[1])
            if alarm is not None:
                alarm.restore(alarm_state)
        for name, alarm in self.alarms.items():
            if name not in saved['alarms']:
                alarm.restore(REST_STATE)
        for observer, observer_state in zip(self.observers, saved['observers']):
            observer.restore(observer_state)
        self.bottleneck = saved['bottleneck']
        self._last_key, self.last_t_s = saved['last_key'], saved['last_t_s']
        self._fired = [str(x) for x in saved['fired']]
        self._seen_up = set(saved.get('seen_up', ()))


def _apply(alarm: Alarm, command: AlarmCommand, t_s: float) -> List[dict]:
    if command.verb == ACK:
        return alarm.acknowledge(t_s, command.by)
    if command.verb == SHELVE:
        return alarm.shelve(t_s, t_s + 60.0 * command.minutes, command.by)
    if command.verb == UNSHELVE:
        return alarm.unshelve(t_s, command.by)
    if command.verb == OUT_OF_SERVICE:
        return alarm.remove_from_service(t_s, command.by)
    if command.verb == IN_SERVICE:
        return alarm.return_to_service(t_s, command.by)
    raise CommandRefused(f'unknown verb {command.verb!r}')  # pragma: no cover - parsed


def _predicted(tank: int, end: str, minutes: Optional[float], rate_m_min: float) -> str:
    if minutes is None or not math.isfinite(minutes):
        return f'tank {tank}: not heading {end}'
    return f'tank {tank} {end} in {minutes:.1f} min at {rate_m_min * 100.0:+.2f} cm/min'
