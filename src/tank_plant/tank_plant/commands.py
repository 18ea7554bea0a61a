"""The operator's commands to the supervisor, as one table (pure: no rclpy).

Each command topic (tank_msgs_py.contract ``CMD_*``) is parsed by the codec's check of that
topic into the scenario :class:`~tank_plant.scenario.Event` it commands, and described in
words. The supervisor applies the event at the next sample. The Foxglove bridge checks a
client's command with the same table first, so that the operator is told at once why a
command was refused::

    event = command_event(contract.CMD_LEAK, [2, 300.0], limits)   # Event(leak, tank 2)
    describe(event)                                                # 'tank 2 leak 300 kg/min'
"""
from __future__ import annotations

from typing import Any, Callable, Dict

from tank_msgs_py import codec, command_codec, contract
from tank_plant.scenario import (Event, FLOW_MAX, LEAK, LEVEL_SETPOINT, SENSOR, STRUCTURE,
                                 TPM_SETPOINT)


def _structure(data: Any, limits: codec.LineLimits) -> Event:
    return Event(0.0, STRUCTURE, None, codec.parse_structure(data).value)


def _flow_max(data: Any, limits: codec.LineLimits) -> Event:
    index, value, measured = command_codec.parse_cmd_flow_max(list(data), limits)
    return Event(0.0, FLOW_MAX, index, value, measured)


def _leak(data: Any, limits: codec.LineLimits) -> Event:
    tank, value = command_codec.parse_cmd_leak(list(data), limits)
    return Event(0.0, LEAK, tank, value)


def _sensor(data: Any, limits: codec.LineLimits) -> Event:
    tank, mode, value = command_codec.parse_cmd_sensor(data, limits)
    return Event(0.0, SENSOR, tank, value, True, mode)


def _tpm_setpoint(data: Any, limits: codec.LineLimits) -> Event:
    return Event(0.0, TPM_SETPOINT, None, command_codec.parse_cmd_tpm_setpoint(data, limits))


def _level_setpoint(data: Any, limits: codec.LineLimits) -> Event:
    tank, value = command_codec.parse_cmd_level_setpoint(list(data), limits)
    return Event(0.0, LEVEL_SETPOINT, tank, value)


#: The supervisor's command topics and their parsers: the ``data`` field of the message to
#: the event it commands, or codec.InvalidMessage with the reason.
SUPERVISOR_COMMANDS: Dict[str, Callable[[Any, codec.LineLimits], Event]] = {
    contract.CMD_STRUCTURE: _structure,
    contract.CMD_FLOW_MAX: _flow_max,
    contract.CMD_LEAK: _leak,
    contract.CMD_SENSOR: _sensor,
    contract.CMD_TPM_SETPOINT: _tpm_setpoint,
    contract.CMD_LEVEL_SETPOINT: _level_setpoint,
}


def command_event(topic: str, data: Any, limits: codec.LineLimits,
                  unmeasured: bool = False) -> Event:
    """The event a command on ``topic`` with ``data`` asks for (``unmeasured``: a plug
    reaches the plant alone, the supervisor's ``unmeasured:=true``).

    :raises codec.InvalidMessage: the data is refused (NaN, an index outside the line, a
        flow above the maximum, an unknown structure or mode, ...).
    :raises KeyError: ``topic`` is not a supervisor command.
    """
    event = SUPERVISOR_COMMANDS[topic](data, limits)
    if unmeasured and event.kind == FLOW_MAX and event.measured:
        event = Event(event.t_min, event.kind, event.target, event.value, False)
    return event


def describe(event: Event) -> str:
    """A command's event in words, for the logs and the operator."""
    if event.kind == STRUCTURE:
        return f'structure {event.value}'
    if event.kind == FLOW_MAX:
        return (f'q{event.target} maximum {event.value:g} kg/min '
                f'({"" if event.measured else "un"}measured)')
    if event.kind == LEAK:
        return f'tank {event.target} leak {event.value:g} kg/min'
    if event.kind == SENSOR:
        return f'tank {event.target} transmitter {event.mode}' + (
            f' {event.value:g} m' if event.mode in contract.SENSOR_VALUED_MODES else '')
    if event.kind == TPM_SETPOINT:
        return f'TPM setpoint {event.value:g} kg/min'
    if event.kind == LEVEL_SETPOINT:
        return f'tank {event.target} level setpoint {event.value:g} m'
    raise ValueError(f'no description of a {event.kind} event')
