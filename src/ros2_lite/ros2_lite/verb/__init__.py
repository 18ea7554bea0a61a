"""Thin ``ros2`` verbs: argument parsing, a node, and printing; the logic is in ``ros2_lite.api``.

Each command module (run, topic, node, param, interface, bag) has ``add_arguments(parser)``,
which adds its verbs with ``set_defaults(main=...)``; a verb's ``main(args)`` returns an exit
code or raises :class:`CommandError`, which the ``ros2`` entry point prints as one line (exit
code 1).

rclpy is imported inside the helpers here, not at the top: ``ros2 run`` imports this package
too and should start the node without paying for an rclpy import it does not use.
"""
from contextlib import contextmanager
import os
import signal
import threading
import time

# The longest a verb that reports the graph spins to discover it (ros2cli's --spin-time). It
# returns as soon as the graph has settled (api.graph.settled_graph: at least the
# participants' announcement period and 1.2 s, then unchanged for 0.5 s with every endpoint's
# node known): ros2cli asks its daemon, which already knows the graph, but every command here
# discovers the graph itself.
DEFAULT_SPIN_TIME = 15.0
# Verbs that look up one topic wait for it up to this long, returning as soon as it appears.
DEFAULT_TOPIC_WAIT = 5.0


class CommandError(RuntimeError):
    """An error reported to the user as a single line on stderr, with exit code 1."""


def add_verbs(parser, title: str):
    """Add the sub-parsers object for a command's verbs; ``ros2 <command>`` alone prints help."""
    parser.set_defaults(main=None, help_parser=parser)
    return parser.add_subparsers(title=title, metavar='Call `ros2 <command> <verb> -h` for help')


def add_verb(verbs, name: str, main, help_text: str):
    """Add one verb parser whose ``main(args)`` runs it."""
    parser = verbs.add_parser(name, help=help_text, description=help_text)
    parser.set_defaults(main=main, help_parser=parser)
    return parser


def add_node_arguments(parser, spin_time: float | None = None):
    """Add the options of every verb with a node; ``--spin-time`` if ``spin_time`` is given."""
    if spin_time is not None:
        parser.add_argument(
            '--spin-time', type=float, default=spin_time, metavar='SECONDS',
            help=f'Spin time in seconds to wait for discovery (default: {spin_time})')
    parser.add_argument(
        '--use-sim-time', action='store_true',
        help='Enable ROS simulation time (the node takes its time from /clock)')
    parser.add_argument(
        '--no-daemon', action='store_true',
        help='Accepted for compatibility with ros2cli: there is no daemon, never one is used')


def node_name(args=None, default: str | None = None) -> str:
    """Return the node name for a verb: ``-n NAME`` if given, else a hidden per-process name."""
    # A leading underscore hides the node from `ros2 node list` (ros2cli's _ros2cli_ prefix).
    return getattr(args, 'node_name', None) or default or f'_ros2cli_{os.getpid()}'


@contextmanager
def cli_node(args, name: str | None = None, *, signal_handlers: bool = True):
    """Initialise rclpy, yield a node, and always clean up (the Jazzy node shape).

    SIGINT and SIGTERM end a long-running verb normally: rclpy's signal handlers shut the
    context down, spinning raises ``ExternalShutdownException`` (or ``KeyboardInterrupt``), and
    that is swallowed here, after the verb's own ``finally`` blocks have run. A verb that must
    still use the node after the signal passes ``signal_handlers=False`` and uses
    :func:`stop_on_signals` instead.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.parameter import Parameter
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=[], signal_handler_options=None if signal_handlers
               else SignalHandlerOptions.NO)
    node = None
    try:
        overrides = [Parameter('use_sim_time', value=True)] if args.use_sim_time else []
        node = rclpy.create_node(
            node_name(args, name), start_parameter_services=False, parameter_overrides=overrides)
        yield node
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # A signal can also land inside a graph query or a publish, which then fails with
        # "context is invalid": after a shutdown that is the same clean stop, not an error.
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


@contextmanager
def stop_on_signals():
    """Yield an event that SIGINT and SIGTERM set, leaving the ROS context running.

    The previous handlers are restored on exit.
    """
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def settle(node, spin_time: float):
    """Spin until the graph has settled, at most ``spin_time`` s; return its snapshot."""
    from ..api.graph import settled_graph
    return settled_graph(node, spin_time)


def wait_for_node(node, name: str, include_hidden: bool, timeout_s: float) -> bool:
    """Spin until node ``/ns/name`` is in the graph (ros2node's wait_for_node); else False."""
    from ..api.graph import fully_qualified_node_names, spin_for, wait_for

    def found():
        spin_for(node, 0.01)
        return name in fully_qualified_node_names(node.get_node_names_and_namespaces(),
                                                  include_hidden)
    return bool(wait_for(found, timeout_s, poll_s=0.0))


def discover(node, spin_time: float):
    """Spin for ``spin_time`` seconds (e.g. to keep a publisher alive after its last message)."""
    from ..api.graph import spin_for
    deadline = time.monotonic() + spin_time
    while (remaining := deadline - time.monotonic()) > 0:
        spin_for(node, remaining)


def expand_topic(node, topic: str) -> str:
    """Return the fully qualified name of ``topic`` for ``node``.

    :raises CommandError: for an invalid topic name.
    """
    from rclpy.exceptions import InvalidTopicNameException
    from rclpy.expand_topic_name import expand_topic_name
    from rclpy.validate_full_topic_name import validate_full_topic_name
    try:
        expanded = expand_topic_name(topic, node.get_name(), node.get_namespace())
        validate_full_topic_name(expanded)
    except (ValueError, InvalidTopicNameException) as error:
        raise CommandError(' '.join(str(error).split())) from None
    return expanded
