"""Building and receiving the contract's messages with rclpy (values through codec)."""
from __future__ import annotations

from typing import Callable, Optional, Sequence

from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from tank_msgs_py import codec
from tank_msgs_py.ros_qos import topic_qos


def array_msg(values: Sequence[float], fields: Optional[Sequence[str]] = None
              ) -> Float64MultiArray:
    """A Float64MultiArray whose layout names its fields (readable with topic echo)."""
    msg = Float64MultiArray()
    if fields is not None:
        msg.layout.dim = [MultiArrayDimension(label=','.join(fields), size=len(values),
                                              stride=len(values))]
    msg.data = [float(v) for v in values]
    return msg


def subscribe_validated(node: Node, msg_type, topic: str, unpack: Callable,
                        store: Callable, on_update: Optional[Callable[[], None]] = None):
    """Subscribe to a contract topic: ``store(unpack(msg.data))``, then ``on_update()``.

    A message that breaks the contract (codec.InvalidMessage) is logged with its reason and
    dropped, so bad input never reaches a node's state.
    """
    def callback(msg):
        try:
            value = unpack(msg.data)
        except codec.InvalidMessage as exc:
            node.get_logger().error(f'ignored: {exc}')
            return
        store(value)
        if on_update is not None:
            on_update()
    return node.create_subscription(msg_type, topic, callback, topic_qos(topic))
