"""Foxglove bridge node: the tank line live in Foxglove, over the Foxglove WebSocket protocol.

``ros2 run tank_foxglove foxglove_bridge --ros-args -p port:=8765``, then in the Foxglove app
*Open connection* -> *Foxglove WebSocket* -> ``ws://localhost:8765`` (layout:
``docs/foxglove_layout.json``).

What it serves (foxglove-sdk's server, subprotocol ``foxglove.sdk.v1``):

* one channel per topic of the contract (the tank demand topics for tanks 1..N): schema name
  ``pkg/msg/Type``, schema encoding ``ros2msg`` with the installed ``.msg`` definition and
  those of the types it refers to (as rosbag2 stores it), message encoding ``cdr``. The
  serialized bytes the subscription receives are sent unchanged; each message's log time is
  the newest simulated time (``/clock``), 0 before the first tick.
* the server time (capability ``time``): every ``/clock`` tick, so that Foxglove's
  timeline follows the simulated time at any speed. When ``/clock`` goes back (a plant
  started afresh), a new session: clients drop the old run's data.
* client publish (capability ``clientPublish``, encodings ``json`` and ``cdr``) on the
  operator command topics only (``/tank_line/cmd/...``), checked as the supervisor checks them
  (tank_foxglove.client_publish); a valid command is published on the ROS topic with the
  contract's QoS, a refused one is logged and reported to the clients as an error status.

It binds to 127.0.0.1 unless ``host`` says otherwise: the commands are not authenticated.
"""
from __future__ import annotations

import json
import os
import sys

import foxglove
from foxglove.websocket import Capability, ServerListener, StatusLevel
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock

from ros2_lite.api.interfaces import get_message, message_definition
from ros2_lite.api.message import set_message_fields
from tank_foxglove.client_publish import check_command, ClientChannels, COMMANDS, ENCODINGS, \
    Refused
from tank_msgs_py import codec, contract
from tank_msgs_py.param_table import LINE_PARAMETERS, Param
from tank_msgs_py.ros_diagnostics import Heartbeat
from tank_msgs_py.ros_main import run_node
from tank_msgs_py.ros_params import declare_parameters, ParameterError
from tank_msgs_py.ros_qos import topic_qos
from tank_plant.model import LineParams

_BOUND = 'the WebSocket server is bound at start'

PARAMETERS = LINE_PARAMETERS + (
    Param('host', '127.0.0.1', 'Address the WebSocket server binds to (default: this '
          'machine only; commands from clients are not authenticated)', read_only=True,
          why_fixed=_BOUND),
    Param('port', 8765, 'TCP port of the WebSocket server (0: any free port, logged)',
          (0, 65535), read_only=True, why_fixed=_BOUND),
)


def served_topics(n_tanks: int) -> list[tuple[str, str]]:
    """(topic, type) of every topic of a line of ``n_tanks`` tanks, in contract order."""
    out = []
    for topic in contract.TOPICS:
        if topic.name == contract.TANK_DEMAND_PATTERN:
            out += [(contract.tank_topic(i), topic.type) for i in range(1, n_tanks + 1)]
        else:
            out.append((topic.name, topic.type))
    return out


class _Listener(ServerListener):
    """foxglove-sdk's callbacks (on its own threads), handed to the node."""

    def __init__(self, bridge: 'FoxgloveBridge'):
        self.bridge = bridge

    def on_client_advertise(self, client, channel) -> None:
        self.bridge.on_client_advertise(client.id, channel)

    def on_client_unadvertise(self, client, client_channel_id: int) -> None:
        # Also called for each of its channels when a client disconnects.
        self.bridge.client_channels.unadvertise(client.id, client_channel_id)

    def on_message_data(self, client, client_channel_id: int, data: bytes) -> None:
        self.bridge.on_client_message(client.id, client_channel_id, data)


class FoxgloveBridge(Node):

    def __init__(self):
        super().__init__('foxglove_bridge')
        p = declare_parameters(self, PARAMETERS)
        self.limits = codec.LineLimits.of(LineParams.from_parameters(p))
        self.clock_ns = 0
        self.client_channels = ClientChannels()
        self.channels = {}
        self.fox_context = foxglove.Context()
        for topic, type_name in served_topics(self.limits.n_tanks):
            encoding, text = message_definition(type_name)
            self.channels[topic] = foxglove.Channel(
                topic, schema=foxglove.Schema(name=type_name, encoding=encoding,
                                              data=text.encode()),
                message_encoding='cdr', context=self.fox_context)
            self.create_subscription(get_message(type_name), topic,
                                     lambda data, topic=topic: self.on_message(topic, data),
                                     topic_qos(topic), raw=True)
        # Made now, not at the first command: by then the supervisor has matched them, and
        # a command on a volatile topic is not lost to discovery.
        self.command_pubs = {
            topic: self.create_publisher(get_message(contract.find_topic(topic).type), topic,
                                         topic_qos(topic))
            for topic in COMMANDS}
        try:
            self.server = foxglove.start_server(
                name='tank_line', host=p['host'], port=p['port'], context=self.fox_context,
                capabilities=[Capability.ClientPublish, Capability.Time],
                supported_encodings=list(ENCODINGS), server_listener=_Listener(self))
        except Exception as exc:  # foxglove-sdk raises its own error type (port in use, ...)
            raise ParameterError(f"cannot serve on {p['host']}:{p['port']}: {exc}") from None
        self.url = f"ws://{p['host']}:{self.server.port}"
        # The port it serves on, and which process serves it (a respawn serves elsewhere),
        # for tools that find the bridge from /diagnostics.
        self.heartbeat = Heartbeat(self, lambda: (contract.OK, f'serving {self.url}',
                                                  {'port': self.server.port,
                                                   'pid': os.getpid()}))
        self.get_logger().info(f'foxglove bridge: serving {len(self.channels)} topics on '
                               f'{self.url}')

    # --- ROS -> clients ---------------------------------------------------------------

    def on_message(self, topic: str, data: bytes) -> None:
        if topic == contract.CLOCK_TOPIC:
            try:
                stamp = deserialize_message(data, Clock).clock
            except Exception as exc:  # a malformed sample: logged, never fatal
                self.get_logger().error(f'ignored {topic}: {exc}', throttle_duration_sec=1.0)
            else:
                now_ns = stamp.sec * 1_000_000_000 + stamp.nanosec
                if now_ns < self.clock_ns:
                    # A new run (the plant started afresh): clients drop what they hold,
                    # or their plots would draw the new run over the old one.
                    self.get_logger().info(f'{topic} went back to t = {now_ns * 1e-9:g} s: '
                                           'new session')
                    self.server.clear_session()
                self.clock_ns = now_ns
                self.server.broadcast_time(self.clock_ns)
        self.channels[topic].log(bytes(data), log_time=self.clock_ns)

    # --- clients -> ROS (foxglove-sdk's threads) --------------------------------------

    def refuse(self, reason: str) -> None:
        self.get_logger().error(reason)
        self.server.publish_status(reason, StatusLevel.Error)

    def on_client_advertise(self, client_id: int, channel) -> None:
        try:
            self.client_channels.advertise(client_id, channel.id, channel.topic,
                                           channel.encoding, channel.schema_name)
        except Refused as exc:
            self.refuse(str(exc))
        else:
            self.get_logger().info(f'client {client_id} may publish on {channel.topic} '
                                   f'({channel.encoding})')

    def on_client_message(self, client_id: int, channel_id: int, data: bytes) -> None:
        try:
            channel = self.client_channels.lookup(client_id, channel_id)
        except Refused as exc:
            self.refuse(str(exc))
            return
        msg_class = get_message(channel.type_name)
        try:
            if channel.encoding == 'json':
                msg = set_message_fields(msg_class(), json.loads(data))
            else:
                msg = deserialize_message(data, msg_class)
        except Exception as exc:  # whatever a client sends, the node carries on
            self.refuse(f'ignored {channel.topic} from client {client_id}: cannot decode '
                        f'its {channel.encoding} payload ({exc})')
            return
        try:
            what = check_command(channel.topic, getattr(msg, 'data', None), self.limits)
        except codec.InvalidMessage as exc:
            self.refuse(f'ignored {channel.topic} from client {client_id}: {exc}')
            return
        self.command_pubs[channel.topic].publish(msg)
        self.get_logger().info(f'forwarded {what} from client {client_id} on {channel.topic}')

    def destroy_node(self):
        # No callback of the server may reach a node being destroyed.
        self.server.stop()
        super().destroy_node()


def main(args=None):
    return run_node(FoxgloveBridge, args, 'foxglove_bridge')


if __name__ == '__main__':
    sys.exit(main())
