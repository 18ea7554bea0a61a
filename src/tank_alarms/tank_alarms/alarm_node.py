"""The alarm node: the line's alarm system on its topics (docs/alarms.md).

    ros2 run tank_alarms alarm_node --ros-args -p n_tanks:=3

It judges every sample (tank_alarms.samples: the levels, the delivered flows and the
conditions, in order) with the pure :class:`~tank_alarms.line_alarms.LineAlarms`, which the
in-process simulator runs too; between samples it takes the line's health
(``/tank_line/health``: a node stale or in error is ``node_lost``), the supervisor's verdicts
on commands (a refused one is ``command_refused``) and its fallback from the MPC, and the
operator's alarm commands (``/tank_line/cmd/alarm``: ack, shelve, ...; tank_alarms.commands).

It publishes every state change on ``/tank_line/alarms/events`` and the alarm list, latched,
on ``/tank_line/alarms/active``; it logs each change with who made it, and its verdict on each
alarm command on the command log (``/tank_line/command_log``). A bad message is logged and
ignored; a refused command changes nothing.
"""
from __future__ import annotations

import json
import sys

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, String

from tank_msgs_py import checkpoint, codec, command_codec, contract
from tank_msgs_py.param_table import LINE_PARAMETERS, STATE_FILE
from tank_msgs_py.ros_diagnostics import Heartbeat, status_level
from tank_msgs_py.ros_main import run_node
from tank_msgs_py.ros_messages import subscribe_validated
from tank_msgs_py.ros_params import declare_parameters
from tank_msgs_py.ros_qos import topic_qos
from tank_msgs_py.sync import APPLIED, CONDITIONS, LEVELS
from tank_plant.model import LineParams

from tank_alarms.commands import CommandRefused
from tank_alarms.line_alarms import announced_fallback, LineAlarms
from tank_alarms.samples import AlarmInbox, judge_ready

PARAMETERS = LINE_PARAMETERS + (STATE_FILE,)
#: What the alarm node reads of a command log entry (the contract's layout).
COMMAND_LOG_KEYS = ('topic', 'accepted', 'text')


class AlarmNode(Node):

    def __init__(self, node_name: str = contract.ALARMS_NODE, **node_options):
        super().__init__(node_name, **node_options)
        p = declare_parameters(self, PARAMETERS, {})
        self.params = LineParams.from_parameters(p)
        self.limits = codec.LineLimits.of(self.params)
        self.alarms = LineAlarms(self.params, p['dt_s'])
        self.inbox = AlarmInbox(p['dt_s'])
        self.state_file = p['state_file']
        saved = checkpoint.load(self.state_file)
        if saved is not None:
            self.alarms.restore(saved['alarms'])
            self.inbox.restore(saved['inbox'])
            self.get_logger().warning(f'alarms: continuing from {self.state_file}')
        self.pub_events = self.create_publisher(String, contract.ALARM_EVENTS,
                                                topic_qos(contract.ALARM_EVENTS))
        self.pub_active = self.create_publisher(String, contract.ALARMS_ACTIVE,
                                                topic_qos(contract.ALARMS_ACTIVE))
        self.pub_verdicts = self.create_publisher(String, contract.COMMAND_LOG,
                                                  topic_qos(contract.COMMAND_LOG))
        limits = self.limits
        for topic, part, unpack in (
                (contract.LEVELS, LEVELS, lambda d: codec.unpack_levels(d, limits)),
                (contract.APPLIED_FLOWS, APPLIED, lambda d: codec.unpack_flows(d, limits)),
                (contract.CONDITIONS, CONDITIONS,
                 lambda d: codec.unpack_conditions(d, limits))):
            subscribe_validated(self, Float64MultiArray, topic, unpack,
                                lambda stamped, part=part: self.inbox.add(part, *stamped),
                                self.judge_samples)
        subscribe_validated(self, String, contract.COMMAND_LOG,
                            lambda d: command_codec.unpack_json(d, contract.COMMAND_LOG,
                                                                COMMAND_LOG_KEYS),
                            self.on_command_log)
        subscribe_validated(self, String, contract.FALLBACK, announced_fallback,
                            self.on_fallback)
        sub = self.create_subscription
        sub(DiagnosticArray, contract.HEALTH, self.on_health, topic_qos(contract.HEALTH))
        sub(String, contract.CMD_ALARM, self.on_alarm_command, topic_qos(contract.CMD_ALARM))
        self.heartbeat = Heartbeat(self, self.alarms.status)
        self.publish([], listed=True)
        self.get_logger().info(f'alarms: {len(self.alarms.alarms)} alarms on a line of '
                               f'{self.params.n_tanks} tanks')

    # --- per sample -------------------------------------------------------------------

    def judge_samples(self) -> None:
        judged, events = judge_ready(self.alarms, self.inbox)
        if judged:
            # The list as of the newest sample judged (its t_s), changed or not.
            self.publish(events, listed=True)
        if self.state_file and self.inbox.last_k is not None:
            checkpoint.save(self.state_file, {'alarms': self.alarms.state(),
                                              'inbox': self.inbox.state()})

    # --- between samples --------------------------------------------------------------

    def on_health(self, msg: DiagnosticArray) -> None:
        levels, messages = {}, {}
        for status in msg.status:
            level = status_level(status)
            if not 0 <= level < len(contract.LEVEL_NAMES):
                self.get_logger().error(f'ignored {contract.HEALTH}: level {level} of '
                                        f'{status.name!r} is none of OK..STALE')
                return
            levels[status.name], messages[status.name] = level, status.message
        self.publish(self.alarms.health(levels, messages))

    def on_command_log(self, entry: dict) -> None:
        self.publish(self.alarms.command_verdict(str(entry['topic']), bool(entry['accepted']),
                                                 str(entry['text'])))

    def on_fallback(self, announced) -> None:
        # Stamped with the sample the fallback applies from, as the simulator has it.
        t_s, text = announced
        self.publish(self.alarms.fallback(text, t_s=t_s))

    def on_alarm_command(self, msg: String) -> None:
        try:
            events = self.alarms.command(msg.data)
        except CommandRefused as exc:
            self.get_logger().error(f'alarm command refused: {exc}')
            self.verdict(False, str(exc))
            return
        self.get_logger().info(f'alarm command accepted: {msg.data!r}')
        self.verdict(True, msg.data)
        self.publish(events)

    # --- out --------------------------------------------------------------------------

    def verdict(self, accepted: bool, text: str) -> None:
        self.pub_verdicts.publish(String(data=command_codec.pack_command_log(
            contract.CMD_ALARM, accepted, text, self.alarms.last_t_s)))

    def publish(self, events, listed: bool = False) -> None:
        """Each event on the events topic and in the log, then the alarm list (latched) if
        anything changed or ``listed``."""
        for event in events:
            self.pub_events.publish(String(data=json.dumps(event)))
            by = f' by {event["by"]}' if event['by'] else ''
            self.get_logger().info(f"alarm {event['id']} ({event['priority']}) "
                                   f"{event['state']}{by} at {event['t_min']:g} min: "
                                   f"{event['text']}")
        if events or listed:
            self.pub_active.publish(String(data=json.dumps(
                {'t_s': self.alarms.last_t_s, 'alarms': self.alarms.active()})))


def main(args=None):
    return run_node(AlarmNode, args, 'alarm_node')


if __name__ == '__main__':
    sys.exit(main())
