"""A node's parameter table (tank_msgs_py.param_table) declared with ROS descriptors.

Ranges become ``FloatingPointRange`` / ``IntegerRange`` (checked by ROS), choices and array
elements are checked in the on-set callback (``SetParametersResult(successful, reason)``),
and a refused start-up value raises :class:`ParameterError`, which ends the node with
status 2 and the reason (tank_msgs_py.ros_main).

While the node runs, the same callback refuses a change of a read-only row with its reason
(``param_table.fixed_reason``; ``ros2 param set`` prints "Setting parameter failed: <reason>")
and hands an accepted change of a changeable row to the node's applier for it, which takes
it into use at the next sample or refuses it by raising ``ValueError``. The ROS descriptor
is therefore not marked read-only (rclpy would refuse with no reason before the callback
runs): its ``additional_constraints`` say "read-only while the node runs", and a parameter
file (``--params-file``) still sets every row at start.
"""
from __future__ import annotations

from typing import Any, Callable, Dict, Mapping, Optional, Sequence

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter

from tank_msgs_py.param_table import (check_value, DOUBLE_ARRAY, fixed_reason, Param,
                                      STRING_ARRAY)

#: What a node does with an accepted change of a changeable row (raise ValueError to refuse).
Applier = Callable[[Any], None]


class ParameterError(RuntimeError):
    """A parameter given at start-up that the node refuses (the message says why)."""


_ARRAY_TYPES = {DOUBLE_ARRAY: (ParameterType.PARAMETER_DOUBLE_ARRAY,
                               Parameter.Type.DOUBLE_ARRAY),
                STRING_ARRAY: (ParameterType.PARAMETER_STRING_ARRAY,
                               Parameter.Type.STRING_ARRAY)}


def descriptor(p: Param) -> ParameterDescriptor:
    """The ROS descriptor of a table row: description, range, read-only, array type."""
    text = p.description
    if p.choices:
        text += f" (one of: {', '.join(p.choices)})"
    d = ParameterDescriptor(name=p.name, description=text)
    constraints = []
    if p.range is not None and not isinstance(p.default, bool):
        if isinstance(p.default, int):
            d.integer_range = [IntegerRange(from_value=int(p.range[0]), to_value=int(p.range[1]),
                                            step=0)]
        elif isinstance(p.default, float):
            d.floating_point_range = [FloatingPointRange(from_value=float(p.range[0]),
                                                         to_value=float(p.range[1]), step=0.0)]
        else:
            constraints.append(f'each element in [{p.range[0]}, {p.range[1]}]')
    if p.read_only:
        constraints.append('read-only while the node runs')
    d.additional_constraints = '; '.join(constraints)
    if p.array_type is not None:
        d.type = _ARRAY_TYPES[p.array_type][0]
        d.dynamic_typing = False
    return d


def _value(param: Parameter) -> Any:
    value = param.value
    return list(value) if isinstance(value, (list, tuple)) or hasattr(value, 'tolist') \
        else value


def declare_parameters(node: Node, table: Sequence[Param],
                       appliers: Optional[Mapping[str, Applier]] = None) -> Dict[str, Any]:
    """Declare the table's parameters with descriptors, validate overrides, return values.

    ``appliers`` maps each changeable (not read-only) row to the function that applies a new
    value while the node runs.

    :raises ValueError: when a changeable row has no applier or an applier no row.
    """
    by_name = {p.name: p for p in table}
    appliers = dict(appliers or {})
    changeable = {p.name for p in table if not p.read_only}
    if changeable != set(appliers):
        raise ValueError(f'{node.get_name()}: changeable parameters without an applier: '
                         f'{sorted(changeable - set(appliers))}, appliers without a changeable '
                         f'row: {sorted(set(appliers) - changeable)}')
    running = False   # set once every row is declared: from then on a set is a runtime change

    def unchanged(spec, param):
        try:
            current = _value(node.get_parameter(spec.name))
        except ParameterUninitializedException:
            return False
        return type(current) is type(_value(param)) and current == _value(param)

    def on_set(params):
        ours = [(by_name[param.name], param) for param in params if param.name in by_name]
        if running:
            # Setting a value it already has is no change (e.g. `ros2 param load` of a dump):
            # accepted, and nothing is re-applied.
            ours = [(spec, param) for spec, param in ours if not unchanged(spec, param)]
        for spec, param in ours:
            reason = check_value(spec, _value(param))
            if not reason and running and spec.read_only:
                reason = fixed_reason(spec)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        if running:
            for spec, param in ours:
                try:
                    appliers[spec.name](_value(param))
                except ValueError as exc:
                    return SetParametersResult(successful=False, reason=f'{spec.name}: {exc}')
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
    values = {}
    for p in table:
        default = p.default
        if p.array_type is not None and not default:
            default = _ARRAY_TYPES[p.array_type][1]   # declared by type: no value yet
        try:
            node.declare_parameter(p.name, default, descriptor(p))
        except Exception as exc:  # rclpy raises several types for refused overrides
            raise ParameterError(f'parameter {p.name} refused: {exc}') from None
        try:
            value = node.get_parameter(p.name).value
        except ParameterUninitializedException:
            value = None  # an array declared by type only and not overridden
        if value is None:
            value = [] if p.array_type is not None else p.default
        if isinstance(value, (list, tuple)) or p.array_type is not None:
            value = list(value)
        reason = check_value(p, value)
        if reason:
            raise ParameterError(f'parameter refused: {reason}')
        values[p.name] = value
    running = True
    return values
