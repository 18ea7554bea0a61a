"""``ros2 topic list | echo | pub | hz | info | type | find`` (ros2topic), ros2cli's output.

The graph verbs (list, info, type, find) report the settled graph (``api.graph.settled_graph``):
they return once it has not changed for ``api.graph.SETTLE_S`` (0.5 s) with every endpoint's
node known, at most after ``--spin-time``.
"""
import time

import rclpy
from rclpy.clock import Clock
from rclpy.clock import ClockType
from rclpy.duration import Duration
from rclpy.qos import qos_profile_sensor_data
from rclpy.qos import QoSDurabilityPolicy
from rclpy.topic_or_service_is_hidden import topic_or_service_is_hidden

from ..api import graph
from ..api.backlog import BACKLOG_DEPTH
from ..api.backlog import NewestOfBacklog
from ..api import qos
from ..api.interfaces import get_message
from ..api.message import DEFAULT_TRUNCATE_LENGTH
from ..api.message import message_to_csv
from ..api.message import message_to_yaml
from ..api.message import MessageFieldError
from ..api.message import parse_values
from ..api.message import set_message_fields
from ..api.rate import DEFAULT_WINDOW_SIZE
from ..api.rate import RateMeter
from . import add_node_arguments
from . import add_verb
from . import add_verbs
from . import cli_node
from . import CommandError
from . import DEFAULT_SPIN_TIME
from . import DEFAULT_TOPIC_WAIT
from . import discover
from . import expand_topic
from . import settle

# How long `pub` waits for its last messages to be acknowledged by reliable subscribers.
ACK_TIMEOUT_S = 2.0


def _positive_float(text: str) -> float:
    value = float(text)
    if value <= 0:
        raise ValueError('must be positive')
    return value


def _nonnegative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise ValueError('must be non-negative')
    return value


def add_arguments(parser):
    """Add the topic verbs."""
    verbs = add_verbs(parser, 'Verbs')

    sub = add_verb(verbs, 'list', list_main, 'Output a list of available topics')
    add_node_arguments(sub, spin_time=DEFAULT_SPIN_TIME)
    sub.add_argument('-t', '--show-types', action='store_true',
                     help='Additionally show the topic type')
    sub.add_argument('-c', '--count-topics', action='store_true',
                     help='Only display the number of topics discovered')
    sub.add_argument('-a', '--include-hidden-topics', action='store_true',
                     help='Consider hidden topics as well')

    sub = add_verb(verbs, 'echo', echo_main, 'Output messages from a topic')
    add_node_arguments(sub, spin_time=DEFAULT_TOPIC_WAIT)
    sub.add_argument('topic_name', help="Name of the ROS topic to listen to (e.g. '/chatter')")
    sub.add_argument('message_type', nargs='?',
                     help="Type of the ROS message (e.g. 'std_msgs/msg/String')")
    qos.add_qos_arguments(sub, 'subscribe', 'sensor_data')
    sub.add_argument('--csv', action='store_true',
                     help='Output all recursive fields separated by commas (e.g. for plotting)')
    sub.add_argument('--field', help='Echo a selected field of a message (e.g. "pose.x")')
    sub.add_argument('-f', '--full-length', action='store_true',
                     help='Output all elements of arrays, bytes and strings')
    sub.add_argument('-l', '--truncate-length', type=_nonnegative_int,
                     default=DEFAULT_TRUNCATE_LENGTH,
                     help='The length to truncate arrays, bytes, and strings to '
                          f'(default: {DEFAULT_TRUNCATE_LENGTH})')
    sub.add_argument('--flow-style', action='store_true', help='Print collections in flow style')
    sub.add_argument('--once', action='store_true', help='Print the first message received '
                                                         'and then exit')
    sub.add_argument('--backlog', action='store_true',
                     help='Print every sample a transient_local publisher retains for late '
                          'joiners, oldest first (default: only the newest of them, then every '
                          'new one, so that the first message is the current value); the '
                          f'history keeps --qos-depth samples, {BACKLOG_DEPTH} if not given')

    sub = add_verb(verbs, 'pub', pub_main, 'Publish a message to a topic')
    add_node_arguments(sub)
    sub.add_argument('topic_name', help="Name of the ROS topic to publish to (e.g. '/chatter')")
    sub.add_argument('message_type', help="Type of the ROS message (e.g. 'std_msgs/String')")
    sub.add_argument('values', nargs='?', default='{}',
                     help='Values to fill the message with in YAML format (e.g. "data: Hello '
                          'World"), otherwise the message is published with default values')
    sub.add_argument('-r', '--rate', metavar='N', type=_positive_float, default=1.0,
                     help='Publishing rate in Hz (default: 1)')
    sub.add_argument('-p', '--print', metavar='N', type=int, default=1,
                     help='Only print every N-th published message (default: 1)')
    times = sub.add_mutually_exclusive_group()
    times.add_argument('-1', '--once', action='store_true', help='Publish one message and exit')
    times.add_argument('-t', '--times', type=_nonnegative_int, default=0,
                       help='Publish this number of times and then exit')
    sub.add_argument('-w', '--wait-matching-subscriptions', type=_nonnegative_int, default=None,
                     help='Wait until finding the specified number of matching subscriptions. '
                          'Defaults to 1 when using "-1"/"--once"/"--times", otherwise to 0.')
    sub.add_argument('--max-wait-time-secs', type=_positive_float, default=None,
                     help='Give up (exit code 1) when the subscriptions have not matched after '
                          'this many seconds (default: wait as long as it takes)')
    sub.add_argument('--keep-alive', metavar='N', type=_positive_float, default=0.1,
                     help='Keep publishing node alive for N seconds after the last msg '
                          '(default: 0.1)')
    sub.add_argument('-n', '--node-name', help='Name of the created publishing node')
    qos.add_qos_arguments(sub, 'publish', 'default')

    sub = add_verb(verbs, 'hz', hz_main, 'Print the average publishing rate to screen')
    add_node_arguments(sub, spin_time=DEFAULT_TOPIC_WAIT)
    sub.add_argument('topic_name', help="Name of the ROS topic to listen to (e.g. '/chatter')")
    sub.add_argument('-w', '--window', dest='window_size', type=_nonnegative_int,
                     default=DEFAULT_WINDOW_SIZE,
                     help='window size, in # of messages, for calculating rate '
                          f'(default: {DEFAULT_WINDOW_SIZE})')
    sub.add_argument('--wall-time', dest='use_wtime', action='store_true',
                     help='calculates rate using wall time which can be helpful when clock is '
                          'not published during simulation')

    sub = add_verb(verbs, 'type', type_main, "Print a topic's type")
    add_node_arguments(sub, spin_time=DEFAULT_SPIN_TIME)
    sub.add_argument('topic_name', help="Name of the ROS topic to get type (e.g. '/chatter')")

    sub = add_verb(verbs, 'find', find_main, 'Output a list of available topics of a given type')
    add_node_arguments(sub, spin_time=DEFAULT_SPIN_TIME)
    sub.add_argument('topic_type', help="Name of the ROS topic type to filter for (e.g. "
                                        "'std_msg/msg/String')")
    sub.add_argument('-c', '--count-topics', action='store_true',
                     help='Only display the number of topics discovered')
    sub.add_argument('--include-hidden-topics', action='store_true',
                     help='Consider hidden topics as well')

    sub = add_verb(verbs, 'info', info_main, 'Print information about a topic')
    add_node_arguments(sub, spin_time=DEFAULT_SPIN_TIME)
    sub.add_argument('topic_name', help="Name of the ROS topic to get info (e.g. '/chatter')")
    sub.add_argument('-v', '--verbose', action='store_true',
                     help='Prints detailed information like the node name, node namespace, '
                          'topic type, GUID and QoS Profile of the publishers and subscribers')


def list_main(args) -> int:
    """Print the topics of the graph, sorted, optionally with their types."""
    with cli_node(args) as node:
        topics = _visible_topics(settle(node, args.spin_time), args.include_hidden_topics)
        if args.count_topics:
            print(len(topics))
            return 0
        for name, types in topics:
            print(f"{name} [{', '.join(types)}]" if args.show_types else name)
    return 0


def _visible_topics(snapshot, include_hidden: bool):
    """``(name, types)`` of a graph snapshot's topics, hidden ones only if asked for."""
    return [(name, list(types)) for name, types in snapshot[1]
            if include_hidden or not topic_or_service_is_hidden(name)]


def type_main(args) -> int:
    """Print the type(s) of a topic; exit code 1 if it is not in the graph (ros2cli)."""
    with cli_node(args) as node:
        topic = expand_topic(node, args.topic_name)
        for name, types in _visible_topics(settle(node, args.spin_time), True):
            if name == topic:
                for topic_type in types:
                    print(topic_type)
                return 0
    return 1


def find_main(args) -> int:
    """Print the topics of a type (or their number)."""
    from ..api.interfaces import full_type_name
    wanted = full_type_name(args.topic_type)
    with cli_node(args) as node:
        found = [name for name, types in
                 _visible_topics(settle(node, args.spin_time), args.include_hidden_topics)
                 if wanted in types]
    if args.count_topics:
        print(len(found))
    else:
        for name in found:
            print(name)
    return 0


def _find_topic_type(node, topic: str, wait_s: float) -> str:
    """Return the single type of ``topic``, waiting up to ``wait_s`` for it to be discovered."""
    types = graph.wait_for_topic(node, topic, wait_s)
    if not types:
        print(f'WARNING: topic [{topic}] does not appear to be published yet')
        raise CommandError('Could not determine the type for the passed topic')
    if len(types) > 1:
        raise CommandError(f"Cannot echo topic '{topic}', as it contains more than one type: "
                           f"[{', '.join(types)}]")
    return types[0]


def _offered_profiles(node, topic: str):
    return [info.qos_profile for info in node.get_publishers_info_by_topic(topic)]


def _echo_formatter(args):
    truncate_length = None if args.full_length else args.truncate_length

    def select(msg):
        for name in (args.field.split('.') if args.field else []):
            try:
                msg = getattr(msg, name)
            except AttributeError:
                raise CommandError(f"Invalid field '{args.field}': no field '{name}'") from None
        return msg

    def format_message(msg):
        value = select(msg)
        if not hasattr(value, 'get_fields_and_field_types'):
            return str(value) if args.csv else f'{value}\n---'
        if args.csv:
            return message_to_csv(value, truncate_length)
        return message_to_yaml(value, truncate_length, args.flow_style) + '---'
    return format_message


def echo_main(args) -> int:
    """Print the messages of a topic, with a QoS that matches its publishers."""
    format_message = _echo_formatter(args)
    with cli_node(args) as node:
        topic = expand_topic(node, args.topic_name)
        if args.message_type:
            msg_class = get_message(args.message_type)
            graph.wait_for_topic(node, topic, args.spin_time)  # to learn the publishers' QoS
        else:
            msg_class = get_message(_find_topic_type(node, topic, args.spin_time))
        profile, warnings = qos.choose_qos(args, _offered_profiles(node, topic))
        for warning in warnings:
            print(warning)
        received = []
        # A late joiner gets a transient_local publisher's retained samples, oldest first:
        # show only the newest of them (api.backlog), unless the backlog is asked for.
        backlog = None
        if profile.durability == QoSDurabilityPolicy.TRANSIENT_LOCAL and not args.backlog:
            backlog = NewestOfBacklog(time.time_ns())
        elif args.backlog and args.qos_depth is None:
            profile.depth = BACKLOG_DEPTH

        def show(messages):
            for msg in messages:
                if not (args.once and received):
                    print(format_message(msg), flush=True)
                    received.append(True)

        def callback(msg, info):
            if backlog is None:
                show([msg])
            else:
                show(backlog.add(msg, info['source_timestamp'], time.monotonic()))

        node.create_subscription(msg_class, topic, callback, profile)
        # A bounded wait, so that a shutdown by signal is seen even if its wake-up is lost.
        while rclpy.ok(context=node.context) and not (args.once and received):
            rclpy.spin_once(node, timeout_sec=0.05)
            if backlog is not None:
                show(backlog.poll(time.monotonic()))
    return 0


def _wait_for_matching(node, publisher, count: int, timeout_s: float | None) -> bool:
    """Spin until ``publisher`` matches ``count`` subscriptions (forever if timeout is None)."""
    if publisher.get_subscription_count() >= count:
        return True
    print(f'Waiting for at least {count} matching subscription(s)...', flush=True)

    def matched():
        graph.spin_for(node, 0.01)
        return publisher.get_subscription_count() >= count
    while timeout_s is None:
        if graph.wait_for(matched, 1.0, poll_s=0.0):
            return True
    return bool(graph.wait_for(matched, timeout_s, poll_s=0.0))


def pub_main(args) -> int:
    """Publish a message once, N times or at a rate, after waiting for subscribers."""
    msg_class = get_message(args.message_type)
    values = parse_values(args.values)

    def build_message(now_ns: int):
        try:
            return set_message_fields(msg_class(), values, now_ns=now_ns)
        except MessageFieldError as error:
            raise CommandError(f'Failed to populate field: {error}') from None

    build_message(0)  # reject bad values before joining the graph
    times = 1 if args.once else args.times
    wait_count = args.wait_matching_subscriptions
    if wait_count is None:
        wait_count = 1 if times else 0
    with cli_node(args) as node:
        publisher = node.create_publisher(
            msg_class, expand_topic(node, args.topic_name), qos.profile_from_args(args))
        if wait_count and not _wait_for_matching(
                node, publisher, wait_count, args.max_wait_time_secs):
            raise CommandError(
                f'Timed out waiting for {wait_count} matching subscription(s) on '
                f"'{publisher.topic_name}' after {args.max_wait_time_secs} s")
        print('publisher: beginning loop', flush=True)
        count = 0

        def publish():
            nonlocal count
            msg = build_message(node.get_clock().now().nanoseconds)
            count += 1
            if args.print and count % args.print == 0:
                print('publishing #%d: %r\n' % (count, msg), flush=True)
            publisher.publish(msg)

        publish()
        if times != 1:
            node.create_timer(1.0 / args.rate, publish)
            while times == 0 or count < times:
                rclpy.spin_once(node)
        # Exiting right away could drop the last messages: wait until reliable subscribers
        # have acknowledged them, then keep the node alive a little, as ros2cli does.
        publisher.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT_S))
        discover(node, args.keep_alive)
    return 0


def hz_main(args) -> int:
    """Print the publishing rate of a topic about once a second."""
    with cli_node(args) as node:
        topic = expand_topic(node, args.topic_name)
        types = graph.wait_for_topic(node, topic, args.spin_time)
        if not types:
            # ros2cli's hz waits for the topic to appear (until interrupted).
            print(f'WARNING: topic [{topic}] does not appear to be published yet', flush=True)
            while not types:
                types = graph.wait_for_topic(node, topic, 1.0)
        meter = RateMeter(args.window_size)
        clock = Clock(clock_type=ClockType.SYSTEM_TIME) if args.use_wtime else node.get_clock()
        # Raw: the rate needs only the arrival, not a deserialized message.
        node.create_subscription(
            get_message(types[0]), topic, lambda _: meter.add(clock.now().nanoseconds),
            qos_profile_sensor_data, raw=True)
        while True:
            rclpy.spin_once(node, timeout_sec=0.1)
            stats = meter.report()
            if stats is not None:
                print(stats.format(), flush=True)
    return 0


def info_main(args) -> int:
    """Print the type of a topic and its publishers and subscriptions, once the graph settled."""
    with cli_node(args) as node:
        topic = expand_topic(node, args.topic_name)
        # Wait for the topic first (as soon as it appears, as the one-topic verbs wait), then
        # for the graph to settle.
        graph.wait_for_topic(node, topic, min(args.spin_time, DEFAULT_TOPIC_WAIT))
        types = dict(settle(node, args.spin_time)[1]).get(topic)
        if not types:
            raise CommandError(f"Unknown topic '{args.topic_name}'")
        publishers = node.get_publishers_info_by_topic(topic)
        subscriptions = node.get_subscriptions_info_by_topic(topic)
        line_end = '\n\n' if args.verbose else '\n'
        print('Type: %s' % (types[0] if len(types) == 1 else list(types)), end=line_end)
        print('Publisher count: %d' % len(publishers), end=line_end)
        if args.verbose:
            for endpoint in publishers:
                print(endpoint, end=line_end)
        print('Subscription count: %d' % len(subscriptions), end=line_end)
        if args.verbose:
            for endpoint in subscriptions:
                print(endpoint, end=line_end)
    return 0
