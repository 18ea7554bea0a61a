"""The node entry point of every tank-line node (Jazzy's shape: demo_nodes_py talker)."""
from __future__ import annotations

import sys
from typing import Callable

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from tank_msgs_py.ros_params import ParameterError


class NodeExit(RuntimeError):
    """Raised from a callback to end the node with ``status`` (e.g. a lockstep timeout)."""

    status = 1


def run_node(make_node: Callable[[], Node], args=None, program: str = 'node') -> int:
    """Init, spin until SIGINT/SIGTERM, clean up; return the exit status.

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
    except Exception:
        # A SIGTERM can shut the context down while the executor builds its wait set; that
        # surfaces as an RCL error once the context is invalid. Anything else is a bug.
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            heartbeat = getattr(node, 'heartbeat', None)    # its thread must not outlive node
            if heartbeat is not None:
                heartbeat.stop()
            node.destroy_node()
        rclpy.try_shutdown()
    return status
