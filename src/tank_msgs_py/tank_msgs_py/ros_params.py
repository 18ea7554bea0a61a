"""A node's parameter table (tank_msgs_py.param_table) declared with ROS descriptors.

Ranges become ``FloatingPointRange`` / ``IntegerRange`` (checked by ROS), choices and array
elements are checked in the on-set callback (``SetParametersResult(successful, reason)``),
and a refused start-up value raises :class:`ParameterError`, which ends the node with
status 2 and the reason (tank_msgs_py.ros_main).
"""
from __future__ import annotations

from typing import Any, Dict, Sequence

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter

from tank_msgs_py.param_table import check_value, DOUBLE_ARRAY, Param


class ParameterError(RuntimeError):
    """A parameter given at start-up that the node refuses (the message says why)."""


_ARRAY_TYPES = {DOUBLE_ARRAY: (ParameterType.PARAMETER_DOUBLE_ARRAY,
                               Parameter.Type.DOUBLE_ARRAY)}


def descriptor(p: Param) -> ParameterDescriptor:
    """The ROS descriptor of a table row: description, range, read-only, array type."""
    text = p.description
    if p.choices:
        text += f" (one of: {', '.join(p.choices)})"
    d = ParameterDescriptor(name=p.name, description=text, read_only=p.read_only)
    if p.range is not None and not isinstance(p.default, bool):
        if isinstance(p.default, int):
            d.integer_range = [IntegerRange(from_value=int(p.range[0]), to_value=int(p.range[1]),
                                            step=0)]
        elif isinstance(p.default, float):
            d.floating_point_range = [FloatingPointRange(from_value=float(p.range[0]),
                                                         to_value=float(p.range[1]), step=0.0)]
        else:
            d.additional_constraints = f'each element in [{p.range[0]}, {p.range[1]}]'
    if p.array_type is not None:
        d.type = _ARRAY_TYPES[p.array_type][0]
        d.dynamic_typing = False
    return d


def declare_parameters(node: Node, table: Sequence[Param]) -> Dict[str, Any]:
    """Declare the table's parameters with descriptors, validate overrides, return values."""
    by_name = {p.name: p for p in table}

    def on_set(params):
        for param in params:
            spec = by_name.get(param.name)
            reason = check_value(spec, param.value) if spec is not None else None
            if reason:
                return SetParametersResult(successful=False, reason=reason)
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
    return values
