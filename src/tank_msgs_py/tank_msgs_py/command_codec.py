"""The operator commands' messages: the cmd/* topics parsed and validated, and the JSON
String topics that answer them (the command log) or announce a fallback.

Every ``parse_*`` / ``unpack_*`` function raises tank_msgs_py.codec.InvalidMessage with a
reason a person can act on, with the checks of tank_msgs_py.codec (flows [kg/min] in
0..q_max, tanks 1..N, levels [m] in 0..H). Pure Python (no rclpy).
"""
from __future__ import annotations

import json
import re
from typing import Sequence, Tuple

from tank_msgs_py import contract
from tank_msgs_py.codec import (check_flow, check_index, check_length, check_level_setpoint,
                                check_sensor_fault, finite_values, InvalidMessage, LineLimits)

_NODE_NAME = re.compile(r'[A-Za-z][A-Za-z0-9_]{0,254}')


#: What a command log entry holds (contract.COMMAND_LOG): the command's topic, the verdict,
#: what was done or why not, and the newest sample of the one who judged it.
COMMAND_LOG_KEYS = ('topic', 'accepted', 'text', 'last_t_s')
#: What the supervisor's fallback announcement holds (contract.FALLBACK): the sample it
#: applies from [s], the structure it falls back to, and why.
FALLBACK_KEYS = ('t_s', 'structure', 'reason')


def pack_command_log(topic: str, accepted: bool, text: str, last_t_s) -> str:
    """A command log entry (COMMAND_LOG_KEYS) as the JSON text of its String message."""
    return json.dumps(dict(zip(COMMAND_LOG_KEYS, (topic, bool(accepted), text, last_t_s))))


def pack_fallback(t_s: float, structure, reason: str) -> str:
    """The fallback announcement (FALLBACK_KEYS) as the JSON text of its String message."""
    return json.dumps(dict(zip(FALLBACK_KEYS, (float(t_s), str(structure), reason))))


def fallback_text(reason: str, structure) -> str:
    """What a fallback says, in the supervisor's log and in its alarm (node or simulator)."""
    return f'{reason}: switching to {structure}'


def unpack_json(text: str, what: str, keys: Sequence[str]) -> dict:
    """A JSON object with at least ``keys`` (the String topics that carry JSON: the command
    log, the fallback)."""
    try:
        value = json.loads(text)
    except (TypeError, ValueError) as exc:
        raise InvalidMessage(f'{what}: not JSON ({exc})') from None
    if not isinstance(value, dict) or not all(k in value for k in keys):
        raise InvalidMessage(f'{what}: expected a JSON object with {", ".join(keys)}, got '
                             f'{text[:80]!r}')
    return value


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
    values = finite_values(data, what)
    index = check_index(values[0], 0, limits.n_tanks, what, 'flow index')
    measured = True
    if len(values) == 3:
        if values[2] not in (0.0, 1.0):
            raise InvalidMessage(f'{what}: measured must be 1 or 0, got {values[2]:g}')
        measured = values[2] == 1.0
    return index, check_flow(values[1], limits, what, 'flow maximum'), measured


def parse_cmd_leak(data: Sequence[float], limits: LineLimits) -> Tuple[int, float]:
    """(tank, leak [kg/min]) of ``[tank, leak]``."""
    what = contract.CMD_LEAK
    check_length(data, 2, what)
    values = finite_values(data, what)
    tank = check_index(values[0], 1, limits.n_tanks, what, 'tank')
    return tank, check_flow(values[1], limits, what, 'leak')


def parse_cmd_sensor(text: str, limits: LineLimits) -> Tuple[int, str, float]:
    """(tank, mode, value [m]) of ``"TANK MODE [VALUE]"`` (contract.SENSOR_MODES).

    ``stuck`` and ``spike`` need VALUE (the stuck reading, in 0..H; the spike's offset);
    the other modes take none.
    """
    what = contract.CMD_SENSOR
    words = text.split() if isinstance(text, str) else []
    if len(words) not in (2, 3):
        raise InvalidMessage(f'{what}: expected "TANK MODE [VALUE]", got {text!r}')
    try:
        tank_number = float(words[0])
        value = float(words[2]) if len(words) == 3 else None
    except ValueError:
        raise InvalidMessage(f'{what}: expected "TANK MODE [VALUE]" with numbers for TANK and '
                             f'VALUE, got {text!r}') from None
    tank = check_index(finite_values([tank_number], what)[0], 1, limits.n_tanks, what, 'tank')
    mode = words[1]
    if mode not in contract.SENSOR_MODES:
        raise InvalidMessage(f"{what}: unknown mode '{mode}', expected one of "
                             f"{', '.join(contract.SENSOR_MODES)}")
    valued = mode in contract.SENSOR_VALUED_MODES
    if valued != (value is not None):
        raise InvalidMessage(f'{what}: mode {mode} takes '
                             + ('a value [m]' if valued else 'no value'))
    value = finite_values([value], what)[0] if valued else 0.0
    return (tank,) + check_sensor_fault(mode, value, tank, limits, what)


def parse_cmd_tpm_setpoint(value: float, limits: LineLimits) -> float:
    what = contract.CMD_TPM_SETPOINT
    return check_flow(finite_values([value], what)[0], limits, what, 'TPM setpoint')


def parse_cmd_level_setpoint(data: Sequence[float], limits: LineLimits) -> Tuple[int, float]:
    what = contract.CMD_LEVEL_SETPOINT
    check_length(data, 2, what)
    values = finite_values(data, what)
    tank = check_index(values[0], 1, limits.n_tanks, what, 'tank')
    return tank, check_level_setpoint(values[1], tank, limits, what)
