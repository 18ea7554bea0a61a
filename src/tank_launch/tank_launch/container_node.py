"""The line's node container: several of its nodes on one executor in one process.

``ros2 run tank_launch line_container --ros-args -r __node:=stations
-p nodes:="[src_tank_1, src_tank_2]" -p src_tank_1:structure:=src_tracking ...``

What it may hold, and how each node gets its parameters, is tank_launch.composition. Each
node is the class its own executable runs, made with its name and its own arguments; the
container adds a node of its own (named by ``-r __node:=``, default ``line_container``) that
declares ``nodes``. The process is one fault domain: a node whose parameters are refused
ends it with status 2 before anything spins, and a node's fatal error ends it whole.
Process-wide tuning that a node does when it owns its process (the MPC's malloc settings)
is not done here.
"""
from __future__ import annotations

import importlib
import sys

from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node

from tank_launch.composition import CompositionError, DEFAULT_CONTAINER, parse_entries
from tank_msgs_py.param_table import Param, STRING_ARRAY
from tank_msgs_py.ros_main import run_nodes
from tank_msgs_py.ros_params import declare_parameters

PARAMETERS = (
    Param('nodes', [], 'The nodes this container holds: NAME or NAME=PACKAGE/EXECUTABLE '
          '(tank_launch.composition)', array_type=STRING_ARRAY, read_only=True,
          why_fixed='a container holds the nodes it was started with'),
)


class LineContainer(Node):
    """The container's own node: it declares what the container holds."""

    def __init__(self):
        super().__init__(DEFAULT_CONTAINER)
        nodes = declare_parameters(self, PARAMETERS)['nodes']
        try:
            self.composed = parse_entries(nodes)
        except CompositionError as exc:
            raise ValueError(f'parameter nodes refused: {exc}') from None


class _WithoutDefaultEventHandlers:
    """A composed node's publishers and subscriptions get no rclpy default event handlers.

    rclpy gives every endpoint two (incompatible QoS, incompatible type: warnings only), and
    its executor checks each ready waitable against a list of all of them, a cost quadratic
    in their number on every wait: with 52 nodes on one executor that was most of a sample
    (docs/deployment.md, "Composition"). Callbacks a node gives itself are kept.
    """

    def create_publisher(self, *args, event_callbacks=None, **kwargs):
        return super().create_publisher(*args, event_callbacks=event_callbacks or
                                        PublisherEventCallbacks(use_default_callbacks=False),
                                        **kwargs)

    def create_subscription(self, *args, event_callbacks=None, **kwargs):
        return super().create_subscription(
            *args, event_callbacks=event_callbacks or
            SubscriptionEventCallbacks(use_default_callbacks=False), **kwargs)


def make_composed(entry):
    """The node of one entry (tank_launch.composition.Composed), with its own arguments."""
    module, cls = entry.factory.split(':')
    node_class = getattr(importlib.import_module(module), cls)
    composed = type(node_class.__name__, (_WithoutDefaultEventHandlers, node_class), {})
    return composed(entry.name, cli_args=entry.cli_args())


def main(args=None):
    def make_nodes():
        container = LineContainer()
        yield container
        for entry in container.composed:
            yield make_composed(entry)
        container.get_logger().info(
            f"holds {', '.join(e.name for e in container.composed)}")

    return run_nodes(make_nodes, args, 'line_container')


if __name__ == '__main__':
    sys.exit(main())
