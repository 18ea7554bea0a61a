"""Every node's heartbeat on /diagnostics (diagnostic_msgs/DiagnosticArray), on the wall clock.

The heartbeat runs on a steady (wall) clock, not the simulated /clock: a node that is dead
or hung stops beating whatever the simulation speed, and the supervisor sees it STALE after
``contract.HEARTBEAT_MISSES`` periods. The period follows the line's pace, which the plant
publishes latched on ``contract.PACE`` (:func:`tank_msgs_py.pace.heartbeat_period_s`: 0.05 s
at x60, 1 s at x1, 0.5 s in lockstep or before the pace is heard), and every beat names it
(``contract.HEARTBEAT_PERIOD_KEY``), so a watcher times each node out on its own period and
a node started by hand beats as one started by the start script. Each beat also carries the
node's matched endpoints (:func:`matched_endpoints`), from which the start script sees that
every subscription has matched its publishers before it starts the line.

The beats come from a thread of their own, not from an executor timer: every wake of an rclpy
executor costs about a millisecond of CPU (measured here on an idle node: a 20 Hz timer
alone took 2 % of a core, the 20 Hz heartbeat on a timer 3.3 %, this one 1.1 %; with the
timer, the 53 processes of a 50-tank line spent most of the 2 cores on beating and ran 5x
slower in lockstep than with one beat per 0.5 s). The executor
only proves every :data:`EXECUTOR_PROOF_PERIOD_S` that it still runs, and the thread beats
while that proof is at most :data:`EXECUTOR_STALL_S` old: a killed or stopped (SIGSTOP)
process stops beating at once, as before, and a node whose executor is stuck in a callback
stops within EXECUTOR_STALL_S.
"""
from __future__ import annotations

import json
import threading
import time
from typing import Callable, Dict, Optional, Tuple

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from tank_msgs_py import contract
from tank_msgs_py.pace import heartbeat_period_s, Pace
from tank_msgs_py.ros_pace import follow_pace
from tank_msgs_py.ros_qos import topic_qos

#: (level, message, values) of a node's state: contract.OK/WARN/ERROR, text, key -> value.
State = Tuple[int, str, Dict[str, str]]


def status_level(status: DiagnosticStatus) -> int:
    """The level of a received status as an int (rclpy gives a byte field as bytes)."""
    return status.level[0] if isinstance(status.level, bytes) else int(status.level)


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


#: How often the executor proves to the heartbeat thread that it still runs [s of wall time].
EXECUTOR_PROOF_PERIOD_S = 0.25
#: The thread beats only while the executor's proof is at most this old [s]: longer than any
#: callback of the line's nodes takes (an MPC solve: tens of ms), so that only a stuck
#: executor silences the heartbeat.
EXECUTOR_STALL_S = 1.0


class Heartbeat:
    """Publishes ``state()`` of ``node`` on /diagnostics at the line's heartbeat period (wall
    time), from its own thread, while the node's executor runs (module docstring).

    ``state`` is called from that thread: it must only read the node (a snapshot of a few
    attributes); when it raises, the beat carries the last state it returned.
    """

    def __init__(self, node: Node, state: Callable[[], State]):
        self.node = node
        self.state = state
        self.pub = node.create_publisher(DiagnosticArray, contract.DIAGNOSTICS,
                                         topic_qos(contract.DIAGNOSTICS))
        self._proof_s = time.monotonic()
        self._matched: Dict[str, str] = {}
        #: The period the thread beats at [s]: from the plant's pace (read by the thread).
        self.period_s = heartbeat_period_s()
        follow_pace(node, self._paced)
        self._prove_alive()
        self.timer = node.create_timer(EXECUTOR_PROOF_PERIOD_S, self._prove_alive,
                                       clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._last_state: Optional[State] = None
        self._failed = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True,
                                        name=f'heartbeat of {node.get_name()}')
        self._thread.start()

    def _prove_alive(self) -> None:
        """In the executor: the proof that it runs, and the matched endpoints of the node.

        The endpoints are counted here, every EXECUTOR_PROOF_PERIOD_S, not for every beat:
        they change only when peers come and go, and counting them per beat was half the
        heartbeat's cost (measured on an idle node: 2.3 % of a core with them counted per
        beat, 1.1 % this way).
        """
        publishers, subscriptions = matched_endpoints(self.node)
        self._matched = {contract.MATCHED_PUBLISHERS: json.dumps(publishers),
                         contract.MATCHED_SUBSCRIPTIONS: json.dumps(subscriptions)}
        self._proof_s = time.monotonic()

    def _paced(self, pace: Pace) -> None:
        """The plant's pace (dt_s, speed; speed 0: lockstep): the period of the next beats."""
        self.period_s = heartbeat_period_s(pace)

    def _run(self) -> None:
        next_s = time.monotonic()
        while not self._stop.wait(max(0.0, next_s - time.monotonic())):
            now = time.monotonic()
            # The next beat one period on; after a pause (a SIGSTOP) from now, not in a burst.
            next_s = max(next_s + self.period_s, now)
            if now - self._proof_s > EXECUTOR_STALL_S:
                continue
            try:
                self.beat()
            except Exception as exc:
                if not self.node.context.ok():      # shutting down: the node goes with it
                    return
                if not self._failed:
                    self._failed = True
                    self.node.get_logger().error(f'heartbeat failed (retrying): {exc!r}')

    def stop(self) -> None:
        """Stop beating (before the node is destroyed)."""
        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)

    def _current_state(self) -> State:
        try:
            self._last_state = self.state()
        except Exception:
            if self._last_state is None:
                raise
        return self._last_state

    def beat(self) -> None:
        """Publish one beat now."""
        level, message, values = self._current_state()
        values = dict(values, **self._matched)
        values[contract.HEARTBEAT_PERIOD_KEY] = f'{self.period_s:g}'
        msg = DiagnosticArray()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.status = [status_msg(self.node.get_name(), level, message, values)]
        self.pub.publish(msg)
