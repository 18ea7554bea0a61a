"""Building and receiving the contract's messages with rclpy (values through codec)."""
from __future__ import annotations

from typing import Callable, Optional, Sequence

from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from tank_msgs_py import codec
from tank_msgs_py.ros_qos import topic_qos


def array_msg(values: Sequence[float], fields: Optional[Sequence[str]] = None,
              publisher: Optional[str] = None,
              received_from: Optional[str] = None) -> Float64MultiArray:
    """A Float64MultiArray whose layout names its fields (readable with topic echo).

    ``publisher``: a second, empty dimension labelled with the publisher's node name
    (codec.publisher_label), which a receiver reads with :func:`publisher_of_msg`;
    ``received_from``: likewise, the publisher of the setpoints a receipt acknowledges
    (codec.received_from_label).
    """
    msg = Float64MultiArray()
    label = ','.join(fields) if fields is not None else ''
    dims = [MultiArrayDimension(label=label, size=len(values), stride=len(values))]
    for name, labelled in ((publisher, codec.publisher_label),
                           (received_from, codec.received_from_label)):
        if name is not None:
            dims.append(MultiArrayDimension(label=labelled(name), size=0, stride=0))
    if len(dims) > 1 or fields is not None:
        msg.layout.dim = dims
    msg.data = [float(v) for v in values]
    return msg


def publisher_of_msg(msg: Float64MultiArray) -> str:
    """The publisher a message names in its layout ('' if it names none)."""
    return codec.publisher_of([d.label for d in msg.layout.dim])


def subscribe_validated(node: Node, msg_type, topic: str, unpack: Callable,
                        store: Callable, on_update: Optional[Callable[[], None]] = None,
                        on_message: Optional[Callable[[object, dict], None]] = None,
                        with_labels: bool = False):
    """Subscribe to a contract topic: ``store(unpack(msg.data))``, then ``on_update()``.

    A message that breaks the contract (codec.InvalidMessage) is logged with its reason and
    dropped, so bad input never reaches a node's state. ``on_message(msg, info)``, if
    given, sees each valid message and its rmw message info (source_timestamp [ns], ...)
    before ``store``. ``with_labels``: ``store(value, labels)``, with the message's layout
    labels (which name its publisher, codec.publisher_of).
    """
    def callback(msg, info):
        try:
            value = unpack(msg.data)
        except codec.InvalidMessage as exc:
            node.get_logger().error(f'ignored: {exc}')
            return
        if on_message is not None:
            on_message(msg, info)
        if with_labels:
            store(value, [d.label for d in msg.layout.dim])
        else:
            store(value)
        if on_update is not None:
            on_update()
    return node.create_subscription(msg_type, topic, callback, topic_qos(topic))
