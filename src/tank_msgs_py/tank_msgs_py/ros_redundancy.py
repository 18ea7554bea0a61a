"""The ROS side of a redundant pair (the decisions are tank_msgs_py.redundancy's, pure).

:class:`PairShell` gives a controller node (a station, the MPC) what its
:class:`~tank_msgs_py.redundancy.Arbiter` needs from the graph: the drive command, the
partner's presence (its node in the graph), the source time of the message that completed a
sample (the reference both members measure from), and a wall-clock check of the takeover
deadline. The check runs in a timer, and the takeover itself in a guard condition's
callback: rclpy's executor runs ready timers before ready subscriptions, so a partner's
answer that came in just before the deadline is taken (and seen) before the takeover is
decided.

In real time it also reads the plant's setpoint receipts (contract.SETPOINT_RECEIPTS): a
partner's answer that reached the plant but not this member (the link between the two
members down, or going down as the answer is sent) counts as seen, so the member does not
take that sample over and give the valve a second driver.
"""
from __future__ import annotations

import time
from typing import Callable, Optional

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, String

from tank_msgs_py import checkpoint, codec, command_codec, contract
from tank_msgs_py.redundancy import Arbiter, PUBLISH, WAIT
from tank_msgs_py.ros_messages import publisher_of_msg, subscribe_validated
from tank_msgs_py.ros_pace import PacedDeadline
from tank_msgs_py.ros_qos import topic_qos

#: Wall seconds between looks for the partner's node in the graph.
PARTNER_LOOK_S = 0.2
#: Wall seconds after its restart in which a member takes over nothing: discovery takes ~50 ms
#: here with outliers of 2 s (docs/design.md §5), and a member that has not matched its partner's
#: answers would take the valves from a live partner. (At the line's start, the start gate
#: waits until every endpoint has matched.)
DISCOVERY_GRACE_S = 3.0


class PairShell:
    """Feeds a member's Arbiter from ``node``; :meth:`offer` publishes or holds a reply.

    ``parameters``: the node's values (role, dt_s, takeover_s: param_table's
    REDUNDANCY_PARAMETERS; takeover_s FROM_PACE: from the line's pace, tank_msgs_py.pace);
    ``limits``: the line's, to validate the receipts; ``saved``: its checkpoint, whose
    ``pair`` entry (Arbiter.state) makes a restarted member that knew its partner stand by.
    The timed part (the partner look, the deadline check, the receipts) is set up the first
    time the takeover time is > 0 (real time), and only then.
    """

    def __init__(self, node: Node, parameters: dict, limits: codec.LineLimits,
                 saved: Optional[dict] = None):
        pair = (saved or {}).get('pair', {})
        arbiter = Arbiter(node.get_name(), parameters['role'], parameters['dt_s'], 0.0,
                          partner_known=bool(pair.get('partner_known')),
                          started_s=time.time(),
                          # Only a restarted member (the start gate matched everyone else).
                          grace_s=DISCOVERY_GRACE_S if saved is not None else 0.0)
        arbiter.commanded = pair.get('commanded')
        self.node = node
        self.arbiter = arbiter
        self._reference_s: Optional[float] = None
        self._pending: Optional[Callable[[], None]] = None
        self._driving = arbiter.driving
        node.create_subscription(String, contract.CMD_DRIVE, self._on_drive,
                                 topic_qos(contract.CMD_DRIVE))
        self._limits = limits
        self._check = None
        self.takeover = PacedDeadline(node, 'takeover_s', parameters['takeover_s'],
                                      self._set_takeover)

    def _set_takeover(self, takeover_s: float) -> None:
        """The takeover time in force (parameter or pace): the arbiter's, and the timers'."""
        self.arbiter.set_takeover(takeover_s)
        if takeover_s <= 0.0:
            return
        node, wall = self.node, Clock(clock_type=ClockType.STEADY_TIME)
        if self._check is not None:
            self._check.timer_period_ns = int(round(takeover_s / 4.0 * 1e9))
            return
        self._look = node.create_timer(PARTNER_LOOK_S, self._look_for_partner, clock=wall)
        # Runs only while a reply is held, four times per takeover time: at least twice
        # in the window [takeover_s, 1.5 takeover_s) after the reference.
        self._check = node.create_timer(takeover_s / 4.0, self._check_due, clock=wall)
        self._check.cancel()
        self._guard = node.create_guard_condition(self._take_over_if_due)
        # Lockstep has no takeover on time: no receipts needed (nor their traffic).
        limits = self._limits
        subscribe_validated(node, Float64MultiArray, contract.SETPOINT_RECEIPTS,
                            lambda d: codec.unpack_receipt(d, limits),
                            lambda v, labels: self._answered(
                                codec.received_from(labels), v[0]), with_labels=True)

    # --- inputs -------------------------------------------------------------------------

    def on_message(self, _msg, info: dict) -> None:
        """Every input message: its source time is the reference of the sample it completes."""
        stamp = info.get('source_timestamp') if isinstance(info, dict) else None
        self._reference_s = stamp / 1e9 if stamp else time.time()

    def after_message(self, answer: Callable[[], None]) -> Callable[[], None]:
        """``answer`` for a subscription's on_update: the message's reference holds for it
        only (a reply a timer completes, a substitute after a timeout, is referenced now)."""
        def update():
            try:
                answer()
            finally:
                self._reference_s = None
        return update

    def partner_message(self, msg, t_s: float) -> None:
        """A message on a topic the pair publishes: the partner's answer if it names it."""
        self._answered(publisher_of_msg(msg), t_s)

    def _answered(self, publisher: str, t_s: float) -> None:
        """``publisher`` answered sample ``t_s`` (its message, or the plant's receipt)."""
        if publisher == self.arbiter.partner:
            self.arbiter.partner_answered(t_s)
            self._log_change()

    def _on_drive(self, msg: String) -> None:
        try:
            name = command_codec.parse_cmd_drive(msg.data)
        except codec.InvalidMessage as exc:
            self.node.get_logger().error(f'ignored: {exc}')
            return
        self.arbiter.command(name)
        self._log_change()

    def _look_for_partner(self) -> None:
        if not self.arbiter.partner_known and \
                self.arbiter.partner in self.node.get_node_names():
            self.arbiter.partner_seen()
        if self.arbiter.partner_known:
            self._look.cancel()

    # --- the decision -------------------------------------------------------------------

    def offer(self, t_s: float, publish: Callable[[], None]) -> bool:
        """A reply to sample ``t_s`` is ready: publish it now, hold it, or drop it."""
        # A reply computed in a timer (a substitute after a timeout) has no message of its own.
        reference = self._reference_s if self._reference_s is not None else time.time()
        decision = self.arbiter.reply(t_s, reference, time.time())
        self._log_change()
        self._pending = publish if decision == WAIT else None
        if decision == WAIT and self._check is not None:   # WAIT only with a takeover time
            if self._check.is_canceled():
                self._check.reset()
            if self.arbiter.due(time.time()) is not None:
                self._guard.trigger()   # due now (rule 5): decided after pending messages
        if decision == PUBLISH:
            publish()
            return True
        return False

    def answer(self, t_s: float, state_file: str, state: Callable[[], dict],
               publish: Callable[[], None]) -> None:
        """A member's reply to sample ``t_s``, write-ahead: its checkpoint (``state()`` and
        the pair's, to ``state_file`` if one is set) is saved before the reply is published,
        so a process killed between the two resends the reply on restart (the other order
        could lose the sample: restarted one sample behind, reseeded instead of continuing,
        seen in CI). A member that does not drive saves only."""
        def save() -> None:
            if state_file:
                checkpoint.save(state_file, dict(state(), pair=self.arbiter.state()))

        def save_then_publish() -> None:
            save()
            publish()

        if not self.offer(t_s, save_then_publish):
            save()

    def _check_due(self) -> None:
        if self._pending is None:
            self._check.cancel()
        elif self.arbiter.due(time.time()) is not None:
            self._guard.trigger()

    def _take_over_if_due(self) -> None:
        t_s = self.arbiter.due(time.time())
        if t_s is None or self._pending is None:
            return
        self.arbiter.take_over(t_s)
        self._log_change()
        publish, self._pending = self._pending, None
        publish()

    def _log_change(self) -> None:
        if self.arbiter.driving != self._driving:
            self._driving = self.arbiter.driving
            self.node.get_logger().warning(f'{self.arbiter.name}: {self.arbiter.reason}')

    def values(self) -> dict:
        """Heartbeat values: the configured role and whether this member drives."""
        return {'role': self.arbiter.role, 'driving': self.arbiter.driving}
