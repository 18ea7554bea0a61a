"""The node entry point of every tank-line node (Jazzy's shape: demo_nodes_py talker)."""
from __future__ import annotations

import sys
from typing import Callable, Iterable

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.logging import get_logger
from rclpy.node import Node

from tank_msgs_py.line_executor import LineExecutor
from tank_msgs_py.ros_params import ParameterError


class NodeExit(RuntimeError):
    """Raised from a callback to end the node with ``status`` (e.g. a lockstep timeout)."""

    status = 1


def run_node(make_node: Callable[[], Node], args=None, program: str = 'node') -> int:
    """Init, spin until SIGINT/SIGTERM, clean up; return the exit status.

    Refused parameters end the node with status 2 and the reason on stderr; a
    :class:`NodeExit` from a callback with its status and message (logged as fatal).
    """
    return run_nodes(lambda: [make_node()], args, program)


def run_nodes(make_nodes: Callable[[], Iterable[Node]], args=None,
              program: str = 'node') -> int:
    """:func:`run_node` for several nodes on one executor in one process (a container).

    The process is one fault domain: refused parameters of any node end it with status 2
    before anything spins, and a :class:`NodeExit` from any node's callback ends it (every
    node stops). ``make_nodes`` returns an iterable of nodes; a generator yields each as it
    is made, so the nodes made before a refusal are cleaned up too.
    """
    rclpy.init(args=args)
    nodes: list = []
    executor = None
    status = 0
    try:
        try:
            for node in make_nodes():
                nodes.append(node)
        except (ParameterError, ValueError) as exc:
            print(f'{program}: {exc}', file=sys.stderr)
            return 2
        executor = LineExecutor()
        for node in nodes:
            executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except NodeExit as exc:
        logger = nodes[0].get_logger() if len(nodes) == 1 else get_logger(program)
        logger.fatal(str(exc))
        status = exc.status
    except Exception:
        # A SIGTERM can shut the context down while the executor builds its wait set; that
        # surfaces as an RCL error once the context is invalid. Anything else is a bug.
        if rclpy.ok():
            raise
    finally:
        if executor is not None:
            executor.shutdown()            # lets go of the handles of its kept wait set
        for node in nodes:
            heartbeat = getattr(node, 'heartbeat', None)    # its thread must not outlive node
            if heartbeat is not None:
                heartbeat.stop()
            node.destroy_node()
        rclpy.try_shutdown()
    return status
