"""The ROS side of the contract: QoS profiles, message construction, declarative parameters.

Nodes take topic names and layouts from :mod:`tank_msgs_py.contract`, values through
:mod:`tank_msgs_py.codec`, and QoS and messages from here, so no name, layout or QoS is
written twice.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
import sys
from typing import Any, Callable, Dict, Optional, Sequence, Tuple

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.exceptions import ParameterUninitializedException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from tank_msgs_py import contract


def qos_profile(name: str) -> QoSProfile:
    """QoS of a contract profile name (see contract.py's conventions)."""
    # Streams keep 1000 samples: a reliable writer drops what a slow reader has not
    # acknowledged once its history is full, and a recorder must never lose a sample
    # (1000 samples is seconds of lag even in lockstep at full speed).
    depth = {contract.LATCHED: 1, contract.STREAM: 1000, contract.LATCHED_STREAM: 1000,
             contract.CLOCK_QOS: 1000}[name]
    durability = (DurabilityPolicy.TRANSIENT_LOCAL
                  if name in (contract.LATCHED, contract.LATCHED_STREAM)
                  else DurabilityPolicy.VOLATILE)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE, durability=durability)


def topic_qos(topic_name: str) -> QoSProfile:
    """QoS of a topic of the contract (tank demand topics match their pattern)."""
    for topic in contract.TOPICS:
        if topic.name == topic_name:
            return qos_profile(topic.qos)
    if contract.is_tank_topic(topic_name):
        return topic_qos(contract.TANK_DEMAND_PATTERN)
    raise KeyError(f'{topic_name} is not in the topic contract')


def array_msg(values: Sequence[float], fields: Optional[Sequence[str]] = None
              ) -> Float64MultiArray:
    """A Float64MultiArray whose layout names its fields (readable with topic echo)."""
    msg = Float64MultiArray()
    if fields is not None:
        msg.layout.dim = [MultiArrayDimension(label=','.join(fields), size=len(values),
                                              stride=len(values))]
    msg.data = [float(v) for v in values]
    return msg


# --- declarative parameters ------------------------------------------------------------

@dataclass(frozen=True)
class Param:
    """One row of a node's parameter table (generate_parameter_library's spirit)."""

    name: str
    default: Any
    description: str
    #: Inclusive (low, high) for numbers, or for each element of a number array.
    range: Optional[Tuple[float, float]] = None
    #: Allowed values for strings.
    choices: Optional[Tuple[str, ...]] = None
    read_only: bool = False
    #: For array parameters whose default is empty: the ROS parameter type.
    array_type: Optional[int] = None


def _descriptor(p: Param) -> ParameterDescriptor:
    text = p.description
    if p.choices:
        text += f" (one of: {', '.join(p.choices)})"
    d = ParameterDescriptor(name=p.name, description=text, read_only=p.read_only)
    if p.range is not None and isinstance(p.default, bool) is False:
        if isinstance(p.default, int):
            d.integer_range = [IntegerRange(from_value=int(p.range[0]), to_value=int(p.range[1]),
                                            step=0)]
        elif isinstance(p.default, float):
            d.floating_point_range = [FloatingPointRange(from_value=float(p.range[0]),
                                                         to_value=float(p.range[1]), step=0.0)]
        else:
            d.additional_constraints = f'each element in [{p.range[0]}, {p.range[1]}]'
    if p.array_type is not None:
        d.type = p.array_type
        d.dynamic_typing = False
    return d


def check_value(p: Param, value: Any) -> Optional[str]:
    """Why ``value`` is not acceptable for ``p``, or None if it is (None: not set)."""
    if value is None:
        return None
    if p.choices is not None and value not in p.choices:
        return f"{p.name}: '{value}' is not one of {', '.join(p.choices)}"
    if p.range is not None and not isinstance(value, (str, bool)):
        items = value if isinstance(value, (list, tuple)) or hasattr(value, '__len__') \
            else [value]
        for x in items:
            if not (isinstance(x, (int, float)) and math.isfinite(x)
                    and p.range[0] <= x <= p.range[1]):
                return f'{p.name}: {x} outside [{p.range[0]}, {p.range[1]}]'
    return None


class ParameterError(RuntimeError):
    """A parameter given at start-up that the node refuses (the message says why)."""


def declare_parameters(node: Node, table: Sequence[Param]) -> Dict[str, Any]:
    """Declare the table's parameters with descriptors, validate overrides, return values.

    Ranges are checked by ROS for scalars (descriptor ranges) and by our on-set callback for
    choices and array elements; a refused start-up value raises :class:`ParameterError`.
    """
    by_name = {p.name: p for p in table}

    def on_set(params):
        for param in params:
            spec = by_name.get(param.name)
            if spec is None:
                continue
            reason = check_value(spec, param.value)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
    values = {}
    for p in table:
        default = p.default
        if p.array_type is not None and not default:
            default = {ParameterType.PARAMETER_DOUBLE_ARRAY: Parameter.Type.DOUBLE_ARRAY,
                       ParameterType.PARAMETER_STRING_ARRAY: Parameter.Type.STRING_ARRAY,
                       ParameterType.PARAMETER_INTEGER_ARRAY: Parameter.Type.INTEGER_ARRAY
                       }[p.array_type]
        try:
            node.declare_parameter(p.name, default, _descriptor(p))
        except Exception as exc:  # rclpy raises several types for refused overrides
            raise ParameterError(f'parameter {p.name} refused: {exc}') from None
        try:
            value = node.get_parameter(p.name).value
        except ParameterUninitializedException:
            value = None  # an array declared by type only and not overridden
        if value is None:
            value = [] if p.array_type is not None else p.default
        values[p.name] = list(value) if isinstance(value, (list, tuple)) or (
            p.array_type is not None) else value
        reason = check_value(p, values[p.name])
        if reason:
            raise ParameterError(f'parameter refused: {reason}')
    return values


# --- the node's main ------------------------------------------------------------------

class NodeExit(RuntimeError):
    """Raised from a callback to end the node with ``status`` (e.g. a lockstep timeout)."""

    status = 1


def run_node(make_node: Callable[[], Node], args=None, program: str = 'node') -> int:
    """Jazzy's node main: init, spin until SIGINT/SIGTERM, clean up; return the exit status.

    Refused parameters end the node with status 2 and the reason on stderr; a
    :class:`NodeExit` from a callback with its status and message (logged as fatal).
    """
    rclpy.init(args=args)
    node = None
    status = 0
    try:
        try:
            node = make_node()
        except (ParameterError, ValueError) as exc:
            print(f'{program}: {exc}', file=sys.stderr)
            return 2
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except NodeExit as exc:
        node.get_logger().fatal(str(exc))
        status = exc.status
    except RCLError:
        # A SIGTERM can shut the context down while the executor builds its wait set.
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


# --- a controller's stamped inputs ----------------------------------------------------

class SampleInputs:
    """A controller node's inputs, validated and assembled per sample stamp.

    Subscribes to the plant's levels and applied flows and the supervisor's conditions
    (parts ``levels``, ``applied``, ``conditions``); more stamped parts can be added with
    :meth:`subscribe`. A message that breaks the contract is logged and dropped. After every
    accepted message ``on_update()`` is called; :meth:`ready` gives the newest sample whose
    levels came in, once all its required parts are there, until :meth:`answered`.
    """

    LEVELS, APPLIED, CONDITIONS = 'levels', 'applied', 'conditions'

    def __init__(self, node: Node, limits, on_update: Callable[[], None],
                 extra_parts: Sequence[str] = ()):
        from tank_msgs_py import codec
        from tank_msgs_py.sync import SampleAssembler
        self._codec = codec
        self.node = node
        self.on_update = on_update
        self.parts = SampleAssembler([self.LEVELS, self.APPLIED, self.CONDITIONS,
                                      *extra_parts])
        self.target = None
        self.done_key = None
        self.subscribe(contract.LEVELS, lambda d: codec.unpack_levels(d, limits),
                       self._on_levels)
        self.subscribe(contract.APPLIED_FLOWS, lambda d: codec.unpack_flows(d, limits),
                       lambda value: self.parts.add(self.APPLIED, *value))
        self.subscribe(contract.CONDITIONS, lambda d: codec.unpack_conditions(d, limits),
                       lambda c: self.parts.add(self.CONDITIONS, c.t_s, c))

    def subscribe(self, topic: str, unpack: Callable, store: Callable) -> None:
        """Subscribe to a Float64MultiArray topic: ``store(unpack(msg.data))`` if valid."""
        def callback(msg):
            try:
                value = unpack(msg.data)
            except self._codec.InvalidMessage as exc:
                self.node.get_logger().error(f'ignored: {exc}')
                return
            store(value)
            self.on_update()
        self.node.create_subscription(Float64MultiArray, topic, callback, topic_qos(topic))

    def _on_levels(self, value) -> None:
        t_s, levels = value
        self.parts.add(self.LEVELS, t_s, levels)
        if self.done_key is None or self._codec.stamp_key(t_s) > self.done_key:
            self.target = t_s

    def ready(self) -> Optional[float]:
        t_s = self.target
        return t_s if t_s is not None and self.parts.complete(t_s) else None

    def get(self, part: str, t_s: float):
        return self.parts.get(part, t_s)

    def answered(self, t_s: float) -> None:
        """Sample ``t_s`` is dealt with: wait for the next one."""
        self.target = None
        self.done_key = self._codec.stamp_key(t_s)
