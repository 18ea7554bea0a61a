"""The operator's alarm commands, as text on ``contract.CMD_ALARM`` (pure, no rclpy).

One command per message, the verb, what it acts on and who sends it (every change is logged
with its sender): the forms of :data:`USAGE` (docs/alarms.md lists them). ``ALARM`` is an
alarm's id (``level_hh:2``, ``transmitter_bad:1``, ``tpm_moved``,
``node_lost:src_tank_2``: the ids on the active alarms topic). For example::

    ros2 topic pub --once /tank_line/cmd/alarm std_msgs/msg/String "{data: 'ack all by ana'}"

A command that does not parse, names no alarm the line has, or asks for what the alarm's state
does not allow is refused with its reason and changes nothing (:class:`CommandRefused`).
"""
from __future__ import annotations

from dataclasses import dataclass
import math
import re
from typing import Optional

ACK, SHELVE, UNSHELVE, OUT_OF_SERVICE, IN_SERVICE = (
    'ack', 'shelve', 'unshelve', 'out_of_service', 'in_service')
VERBS = (ACK, SHELVE, UNSHELVE, OUT_OF_SERVICE, IN_SERVICE)
ALL = 'all'
#: The longest shelving one command may ask for [min] (a shift).
MAX_SHELVE_MIN = 480.0
#: Each command's form and what it does.
USAGE = (
    ('ack ALARM by NAME', 'acknowledge (and reset a latched alarm)'),
    ('ack all by NAME', 'acknowledge every alarm that waits for it'),
    ('shelve ALARM MINUTES by NAME',
     f"set it aside for MINUTES of the line's time (at most {MAX_SHELVE_MIN:g})"),
    ('unshelve ALARM by NAME', ''),
    ('out_of_service ALARM by NAME', 'remove it for maintenance'),
    ('in_service ALARM by NAME', 'return it'),
)
_NAME = re.compile(r'^[A-Za-z0-9_.\-@]{1,64}$')


class CommandRefused(ValueError):
    """An alarm command that changes nothing; the reason is the message."""


@dataclass(frozen=True)
class AlarmCommand:
    verb: str
    alarm: str              # an alarm id, or ALL (ack only)
    by: str
    minutes: Optional[float] = None   # shelve only


def parse_alarm_command(text: str) -> AlarmCommand:
    """The command in ``text`` (module docstring); CommandRefused says what is wrong."""
    if not isinstance(text, str):
        raise CommandRefused(f'an alarm command is text, got {type(text).__name__}')
    words = text.split()
    usage = ("expected 'VERB ALARM [MINUTES] by NAME' with VERB one of "
             f"{', '.join(VERBS)}")
    if len(words) < 4 or words[-2] != 'by':
        raise CommandRefused(f'{text!r}: {usage} (who sends it: by NAME)')
    verb, alarm, by, rest = words[0], words[1], words[-1], words[2:-2]
    if verb not in VERBS:
        raise CommandRefused(f'{text!r}: unknown verb {verb!r}; {usage}')
    if not _NAME.match(by):
        raise CommandRefused(f'{text!r}: the sender {by!r} is not a name')
    if alarm == ALL and verb != ACK:
        raise CommandRefused(f'{text!r}: only ack takes all')
    if verb == SHELVE:
        if len(rest) != 1:
            raise CommandRefused(f"{text!r}: shelve takes MINUTES: 'shelve ALARM MINUTES by "
                                 "NAME'")
        try:
            minutes = float(rest[0])
        except ValueError:
            raise CommandRefused(f'{text!r}: {rest[0]!r} is not a number of minutes') from None
        if not (math.isfinite(minutes) and 0.0 < minutes <= MAX_SHELVE_MIN):
            raise CommandRefused(f'{text!r}: shelve for 0 < MINUTES <= {MAX_SHELVE_MIN:g}, '
                                 f'got {rest[0]}')
        return AlarmCommand(verb, alarm, by, minutes)
    if rest:
        raise CommandRefused(f'{text!r}: {verb} takes no {" ".join(rest)!r}; {usage}')
    return AlarmCommand(verb, alarm, by)
