"""One alarm's state machine, ISA-18.2 (section 5.8, figure 5), with its detector (pure).

**Detector.** Each sample the alarm's watched value is judged against its row of the table
(tank_alarms.table): beyond the limit, or the condition true. The alarm's condition comes on
once that holds for ``on_delay_samples + 1`` samples in a row, and goes off once the value has
been back inside the limit by the deadband (or the condition false) for
``off_delay_samples + 1`` samples in a row. An event (``judged == EVENT``) is true at one sample
only (its row has no off delay): it comes on, and goes off at the next sample. No value
(None) is not beyond any limit.

**States.** From the condition and the operator:

* ``normal``: the condition off, nothing to acknowledge;
* ``unacknowledged``: the condition came on (the *annunciation*) and nobody acknowledged it;
* ``acknowledged``: the condition on, acknowledged;
* ``rtn_unacknowledged``: the condition went off before anybody acknowledged it;
* ``latched``: a latching alarm whose condition went off: it stays until acknowledged
  (a reset), acknowledged before or not;
* ``shelved``: the operator set it aside until an expiry time (or an unshelve);
* ``suppressed``: suppressed by design (its input is known bad: tank_alarms.line_alarms);
* ``out_of_service``: removed by the operator for maintenance until returned to service.

While shelved, suppressed or out of service an alarm annunciates nothing. On leaving those
states it is judged afresh: if its condition is on it annunciates (``unacknowledged``), else
it is ``normal``. A suppressed alarm's detector restarts (its input was bad), a shelved or
out-of-service one keeps following its value.
"""
from __future__ import annotations

from typing import List, Optional

from tank_alarms.table import (ABOVE, ACKNOWLEDGEABLE, ACKNOWLEDGED, AlarmDef, alarm_id,
                               BELOW, LATCHED, NORMAL, OUT_OF_SERVICE, RTN_UNACKNOWLEDGED,
                               SHELVED, SUPPRESSED, UNACKNOWLEDGED)


#: The checkpoint (state_dict) of an alarm as made: normal, acknowledged, nothing counted or
#: shelved. A line's checkpoint leaves out the alarms in it (LineAlarms.state).
REST_STATE = {'active': False, 'on': 0, 'off': 0, 'acked': True, 'latched': False,
              'shelved_until_t_s': None, 'out_of_service': False, 'suppressed': False,
              'state': NORMAL, 'since_t_s': None, 'text': ''}


class Alarm:
    """One alarm of the line: its row, where it is (a tank, a node or None), its state."""

    def __init__(self, row: AlarmDef, where=None, tank: Optional[int] = None):
        self.row = row
        self.where = where
        self.id = alarm_id(row.kind, where)
        #: The tank the alarm concerns (alarms.json ``tank``; None: the line's).
        self.tank = tank
        self.active = False
        self._on_count = 0
        self._off_count = 0
        self.acked = True
        self.latched = False
        self.shelved_until_t_s: Optional[float] = None
        self.out_of_service = False
        self.suppressed = False
        self.state = NORMAL
        #: Stamp of the last state change [s] and the text of the last annunciation.
        self.since_t_s: Optional[float] = None
        self.text = ''

    # --- the detector -----------------------------------------------------------------

    def _beyond(self, value) -> bool:
        row = self.row
        if value is None:
            return False
        if row.judged == ABOVE:
            return value > (row.limit - row.deadband if self.active else row.limit)
        if row.judged == BELOW:
            return value < (row.limit + row.deadband if self.active else row.limit)
        return bool(value)

    def _detect(self, value) -> None:
        beyond = self._beyond(value)
        if beyond and not self.active:
            self._off_count = 0
            self._on_count += 1
            if self._on_count > self.row.on_delay_samples:
                self.active, self._on_count = True, 0
                if not self._blocked():
                    self.acked, self.latched = False, False
        elif not beyond and self.active:
            self._on_count = 0
            self._off_count += 1
            if self._off_count > self.row.off_delay_samples:
                self.active, self._off_count = False, 0
                if self.row.latching and not self._blocked():
                    self.latched = True
        else:
            self._on_count = self._off_count = 0

    # --- the state --------------------------------------------------------------------

    def _blocked(self) -> bool:
        return (self.out_of_service or self.shelved_until_t_s is not None
                or self.suppressed)

    def _state(self) -> str:
        if self.out_of_service:
            return OUT_OF_SERVICE
        if self.shelved_until_t_s is not None:
            return SHELVED
        if self.suppressed:
            return SUPPRESSED
        if self.active:
            return ACKNOWLEDGED if self.acked else UNACKNOWLEDGED
        if self.latched:
            return LATCHED
        return NORMAL if self.acked else RTN_UNACKNOWLEDGED

    def _rejudge(self) -> None:
        """Leaving shelved, suppressed or out of service: annunciate if on, else normal."""
        if not self._blocked():
            self.acked, self.latched = not self.active, False

    def _changes(self, t_s: float, text: str = '', by: Optional[str] = None) -> List[dict]:
        """The event of a state change, if any. Its text: an operator's action (``by``) says
        what was done; an annunciation what the value is (``text``, kept); any other change
        repeats the annunciation's."""
        state = self._state()
        if state == self.state:
            return []
        self.state, self.since_t_s = state, t_s
        if by is None and state == UNACKNOWLEDGED and text:
            self.text = text
        return [self.event(t_s, text if by is not None else self.text, by)]

    def event(self, t_s: float, text: str, by: Optional[str] = None) -> dict:
        """The alarm's entry in alarms.json and on the alarm events topic."""
        return {'t_min': t_s / 60.0, 'id': self.id, 'kind': self.row.kind, 'tank': self.tank,
                'priority': self.row.priority, 'state': self.state, 'text': text, 'by': by}

    def update(self, t_s: float, value, text: str = '', suppressed: bool = False
               ) -> List[dict]:
        """Sample ``t_s``: judge ``value``; the state changes it makes (events).

        ``suppressed``: the alarm's input is bad this sample (suppression by design).
        ``text`` describes the value, for an annunciation.
        """
        events = []
        if self.shelved_until_t_s is not None and t_s >= self.shelved_until_t_s - 1e-9:
            self.shelved_until_t_s = None
            self._rejudge()
            expired = self._changes(t_s, text)
            for event in expired:
                event['text'] = f"shelving expired: {event['text']}"
            events += expired
        if suppressed:
            if not self.suppressed:
                self.suppressed = True
                self.active, self._on_count, self._off_count = False, 0, 0
        else:
            self._detect(value)
            if self.suppressed:
                self.suppressed = False
                self._rejudge()
        return events + self._changes(t_s, text)

    # --- the operator -----------------------------------------------------------------

    def acknowledge(self, t_s: float, by: str) -> List[dict]:
        """Acknowledge (and reset, if latched); ValueError if there is nothing to."""
        if self.state not in ACKNOWLEDGEABLE:
            raise ValueError(f'{self.id} is {self.state}: nothing to acknowledge')
        self.acked, self.latched = True, False
        return self._changes(t_s, f'acknowledged by {by}', by)

    def shelve(self, t_s: float, until_t_s: float, by: str) -> List[dict]:
        if self.out_of_service:
            raise ValueError(f'{self.id} is out of service: return it to service first')
        self.shelved_until_t_s = until_t_s
        return self._changes(t_s, f'shelved by {by} until {until_t_s / 60.0:g} min', by)

    def unshelve(self, t_s: float, by: str) -> List[dict]:
        if self.shelved_until_t_s is None:
            raise ValueError(f'{self.id} is not shelved')
        self.shelved_until_t_s = None
        self._rejudge()
        return self._changes(t_s, f'unshelved by {by}', by)

    def remove_from_service(self, t_s: float, by: str) -> List[dict]:
        if self.out_of_service:
            raise ValueError(f'{self.id} is out of service already')
        self.out_of_service, self.shelved_until_t_s = True, None
        return self._changes(t_s, f'out of service by {by}', by)

    def return_to_service(self, t_s: float, by: str) -> List[dict]:
        if not self.out_of_service:
            raise ValueError(f'{self.id} is in service')
        self.out_of_service = False
        self._rejudge()
        return self._changes(t_s, f'returned to service by {by}', by)

    # --- checkpoint -------------------------------------------------------------------

    def state_dict(self) -> dict:
        return {'active': self.active, 'on': self._on_count, 'off': self._off_count,
                'acked': self.acked, 'latched': self.latched,
                'shelved_until_t_s': self.shelved_until_t_s,
                'out_of_service': self.out_of_service, 'suppressed': self.suppressed,
                'state': self.state, 'since_t_s': self.since_t_s, 'text': self.text}

    def restore(self, saved: dict) -> None:
        self.active, self._on_count = bool(saved['active']), int(saved['on'])
        self._off_count, self.acked = int(saved['off']), bool(saved['acked'])
        self.latched = bool(saved['latched'])
        until = saved['shelved_until_t_s']
        self.shelved_until_t_s = None if until is None else float(until)
        self.out_of_service = bool(saved['out_of_service'])
        self.suppressed = bool(saved['suppressed'])
        self.state, self.since_t_s = str(saved['state']), saved['since_t_s']
        self.text = str(saved['text'])
