"""A node follows the line's pace (contract.PACE, latched by the plant): tank_msgs_py.pace."""
from __future__ import annotations

from typing import Callable, Optional

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

from tank_msgs_py import codec, contract
from tank_msgs_py.pace import Pace, resolve_deadline_s
from tank_msgs_py.ros_messages import subscribe_validated


def follow_pace(node: Node, on_pace: Callable[[Pace], None]):
    """Call ``on_pace((dt_s, speed))`` with the plant's pace, now if it is latched and at each
    change; a bad message is logged and ignored (the timings in force stay)."""
    return subscribe_validated(node, Float64MultiArray, contract.PACE, codec.unpack_pace,
                               on_pace)


class PacedDeadline:
    """A node's real-time deadline ``name`` (tank_msgs_py.pace.DEADLINE_FRACTIONS): its
    parameter ``value`` if given (>= 0), else the pace's, 0 until the pace is heard.

    ``apply(seconds)`` gets the value in force at once and at each change. ``poll``, if
    given, runs on the wall clock four times per deadline while it is > 0 (nothing arrives
    from a dead peer: the deadline must be looked at), and not at all at 0 (lockstep).
    """

    def __init__(self, node: Node, name: str, value: float, apply: Callable[[float], None],
                 poll: Optional[Callable[[], None]] = None):
        self.node = node
        self.name = name
        self.value = float(value)
        self.apply = apply
        self.poll = poll
        self.timer = None
        self.seconds = resolve_deadline_s(name, self.value, None)
        self._set(self.seconds)
        if self.value < 0.0:
            follow_pace(node, self._paced)

    def _paced(self, pace: Pace) -> None:
        seconds = resolve_deadline_s(self.name, self.value, pace)
        if seconds != self.seconds:
            self.node.get_logger().info(
                f'{self.name} {seconds:g} s, from the line\'s pace (dt {pace[0]:g} s, '
                + (f'x{pace[1]:g})' if pace[1] > 0 else 'lockstep)'))
            self._set(seconds)

    def _set(self, seconds: float) -> None:
        self.seconds = seconds
        self.apply(seconds)
        if self.poll is None:
            return
        if seconds <= 0.0:
            if self.timer is not None:
                self.timer.cancel()
            return
        if self.timer is None:
            self.timer = self.node.create_timer(seconds / 4.0, self.poll,
                                                clock=Clock(clock_type=ClockType.STEADY_TIME))
        else:
            self.timer.timer_period_ns = int(round(seconds / 4.0 * 1e9))
            self.timer.reset()
