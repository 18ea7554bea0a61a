"""Which messages a Foxglove client may publish, and their validation (pure: no rclpy).

A client (the Foxglove app's Publish panel, a script) first *advertises* a channel, naming a
topic, a message encoding and a schema, then sends messages on it. The bridge forwards a
message onto the ROS topic only when

1. the topic is an operator command: ``/tank_line/cmd/structure``, ``cmd/flow_max``,
   ``cmd/leak``, ``cmd/tpm_setpoint``, ``cmd/level_setpoint``, or ``cmd/start`` (which
   starts a line brought up with ``run_system.py --hold``; the plant ignores it once
   started), see :data:`COMMANDS`; anything else, the system's own streams, is refused at
   the advertisement;
2. the schema, if named, is the topic's type in the contract, and the encoding is ``json``
   (what the Foxglove app sends for ros2msg schemas) or ``cdr``;
3. the message passes the same check the supervisor makes of that topic (the codec's
   ``parse_*`` functions, see :func:`check_command`).

The supervisor (the plant for the start) stays the authority: it checks again and applies the
command at the next sample. The bridge checks first so that the operator is told at once, in
Foxglove, why a command was refused.
"""
from __future__ import annotations

from dataclasses import dataclass
import threading
from typing import Any, Callable, Dict, Tuple, Union

from ros2_lite.api.interfaces import full_type_name
from tank_alarms.commands import CommandRefused, parse_alarm_command
from tank_msgs_py import codec, command_codec, contract
from tank_plant.commands import command_event, describe, SUPERVISOR_COMMANDS

#: Message encodings a client may publish in (serverInfo's supportedEncodings).
ENCODINGS = ('json', 'cdr')


class Refused(ValueError):
    """A client channel the bridge does not accept (the reason is the message)."""


def _drive(data: Any, limits: codec.LineLimits) -> str:
    return f'drive {command_codec.parse_cmd_drive(data)}'   # checked as the stations and MPC do


def _start(data: Any, limits: codec.LineLimits) -> str:
    return 'start of the line'   # std_msgs/Empty: nothing to check, as the plant checks nothing


def _alarm(data: Any, limits: codec.LineLimits) -> str:
    """Checked as the alarm node parses it (which alarms exist, it alone knows)."""
    try:
        command = parse_alarm_command(data)
    except CommandRefused as exc:
        raise codec.InvalidMessage(f'{contract.CMD_ALARM}: {exc}') from None
    return f'alarm command {command.verb} {command.alarm} by {command.by}'


def _supervisor_command(topic: str) -> Callable[[Any, codec.LineLimits], str]:
    return lambda data, limits: describe(command_event(topic, data, limits))


#: The operator commands and their check of the message's ``data`` field (None for the
#: start's Empty): the description of the command, or codec.InvalidMessage with the reason.
#: The supervisor's are its own table's (tank_plant.commands).
COMMANDS: Dict[str, Callable[[Any, codec.LineLimits], str]] = {
    **{topic: _supervisor_command(topic) for topic in SUPERVISOR_COMMANDS},
    contract.CMD_START: _start,
    contract.CMD_DRIVE: _drive,
    contract.CMD_ALARM: _alarm,
}


@dataclass(frozen=True)
class CommandChannel:
    """An accepted client channel: the command topic, its ROS type and the encoding."""

    topic: str
    type_name: str
    encoding: str


def accept_channel(topic: str, encoding: str, schema_name: str) -> CommandChannel:
    """The channel a client advertised, if it may publish; :class:`Refused` with why not."""
    if topic not in COMMANDS:
        raise Refused(f'client publish on {topic} refused: only the operator commands '
                      f'{", ".join(COMMANDS)} are accepted')
    type_name = contract.find_topic(topic).type
    if schema_name:
        try:
            named = full_type_name(schema_name)
        except ValueError:
            named = schema_name
        if named != type_name:
            raise Refused(f'client publish on {topic} refused: schema {schema_name} is not '
                          f'the topic\'s type {type_name}')
    if encoding not in ENCODINGS:
        raise Refused(f'client publish on {topic} refused: encoding {encoding!r} is not one '
                      f'of {", ".join(ENCODINGS)}')
    return CommandChannel(topic, type_name, encoding)


def check_command(topic: str, data: Any, limits: codec.LineLimits) -> str:
    """Check a command's ``data`` field as its receiver does; return what it commands.

    :raises codec.InvalidMessage: with the supervisor's reason (NaN, an index outside the
        line, a flow above the maximum, an unknown structure, ...).
    """
    return COMMANDS[topic](data, limits)


class ClientChannels:
    """The channels the clients advertised: accepted, or refused with the reason.

    Keyed by (client id, channel id): each client numbers its own channels. Thread-safe,
    as foxglove-sdk calls its listener from its own threads.
    """

    def __init__(self):
        self._lock = threading.Lock()
        self._channels: Dict[Tuple[int, int], Union[CommandChannel, str]] = {}

    def advertise(self, client_id: int, channel_id: int, topic: str, encoding: str,
                  schema_name: str) -> CommandChannel:
        """Accept the channel (:func:`accept_channel`), or remember why not and raise."""
        try:
            accepted = accept_channel(topic, encoding, schema_name)
        except Refused as exc:
            with self._lock:
                self._channels[(client_id, channel_id)] = str(exc)
            raise
        with self._lock:
            self._channels[(client_id, channel_id)] = accepted
        return accepted

    def unadvertise(self, client_id: int, channel_id: int) -> None:
        with self._lock:
            self._channels.pop((client_id, channel_id), None)

    def lookup(self, client_id: int, channel_id: int) -> CommandChannel:
        """The accepted channel a message came on; :class:`Refused` for any other."""
        with self._lock:
            channel = self._channels.get((client_id, channel_id), 'not advertised')
        if isinstance(channel, str):
            raise Refused(f'ignored a message of client {client_id} on its channel '
                          f'{channel_id}: {channel}')
        return channel
