"""Every node's heartbeat on /diagnostics (diagnostic_msgs/DiagnosticArray), on the wall clock.

The heartbeat runs on a steady (wall) clock, not the simulated /clock: a node that is dead
or hung stops beating whatever the simulation speed, and the supervisor sees it STALE after
``contract.HEARTBEAT_MISSES`` periods. Each beat also carries the node's matched endpoints
(:func:`matched_endpoints`), from which the start script sees that every subscription has
matched its publishers before it starts the line.
"""
from __future__ import annotations

import json
from typing import Callable, Dict, Tuple

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from tank_msgs_py import contract
from tank_msgs_py.ros_qos import topic_qos

#: (level, message, values) of a node's state: contract.OK/WARN/ERROR, text, key -> value.
State = Tuple[int, str, Dict[str, str]]


def status_msg(name: str, level: int, message: str, values: Dict[str, str]
               ) -> DiagnosticStatus:
    return DiagnosticStatus(level=bytes([level]), name=name, message=message,
                            hardware_id=name,
                            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])


def matched_endpoints(node: Node) -> Tuple[Dict[str, int], Dict[str, int]]:
    """The endpoints ``node`` has matched: (publishers, subscriptions), each {topic: count}.

    Per topic the node subscribes to, the publishers its subscription has matched (the
    fewest if it subscribes twice), and per topic it publishes, the subscriptions matched:
    what this node's own participant discovered, which no other process can see.
    """
    def fewest(endpoints, count):
        counts: Dict[str, int] = {}
        for endpoint in endpoints:
            n = count(endpoint)
            counts[endpoint.topic_name] = min(n, counts.get(endpoint.topic_name, n))
        return counts
    return (fewest(node.subscriptions, lambda sub: sub.get_publisher_count()),
            fewest(node.publishers, lambda pub: pub.get_subscription_count()))


class Heartbeat:
    """Publishes ``state()`` of ``node`` on /diagnostics every HEARTBEAT_PERIOD_S."""

    def __init__(self, node: Node, state: Callable[[], State]):
        self.node = node
        self.state = state
        self.pub = node.create_publisher(DiagnosticArray, contract.DIAGNOSTICS,
                                         topic_qos(contract.DIAGNOSTICS))
        self.timer = node.create_timer(contract.HEARTBEAT_PERIOD_S, self.beat,
                                       clock=Clock(clock_type=ClockType.STEADY_TIME))

    def beat(self) -> None:
        level, message, values = self.state()
        publishers, subscriptions = matched_endpoints(self.node)
        values = dict(values, **{contract.MATCHED_PUBLISHERS: json.dumps(publishers),
                                 contract.MATCHED_SUBSCRIPTIONS: json.dumps(subscriptions)})
        msg = DiagnosticArray()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.status = [status_msg(self.node.get_name(), level, message, values)]
        self.pub.publish(msg)
