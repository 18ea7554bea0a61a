"""``ros2 bag record | info | play | reindex`` (ros2bag / rosbag2), on rosbags.

The recorder subscribes with ``raw=True`` and stores the CDR bytes exactly as received, stamped
with the recorder's ROS time; the player publishes those bytes again. Both use the QoS that the
original publishers offered (recorded in the metadata), so a latched (transient local) message
is recorded even if it was published before the recorder started, and is latched again on replay.

The recorder may be killed at any time: it puts what it received on disk, with metadata, at
least every ``--max-cache-duration`` seconds (see :class:`ros2_lite.api.bag.BagWriter`), and
``record --append`` continues a bag that a dead recorder left.
"""
from functools import partial
import time

from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.expand_topic_name import expand_topic_name
from rclpy.qos import QoSHistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import QoSReliabilityPolicy
from rclpy.time import Time
from rosgraph_msgs.msg import Clock

from ..api import bag
from ..api.interfaces import get_message
from ..api.qos import compatible_profile
from ..api.qos import replay_profile
from . import add_node_arguments
from . import add_verb
from . import add_verbs
from . import cli_node
from . import CommandError
from . import stop_on_signals

# rosbag2 keeps looking for new topics to record at this period.
DISCOVERY_PERIOD_S = 0.1
# The recorder keeps every sample until it is written, so bursts are not lost.
RECORDER_QOS = QoSProfile(history=QoSHistoryPolicy.KEEP_ALL, depth=0)
# rclcpp::ClockQoS, used by rosbag2 for /clock.
CLOCK_QOS = QoSProfile(depth=1, reliability=QoSReliabilityPolicy.BEST_EFFORT)
DEFAULT_CLOCK_HZ = 40.0
ACK_TIMEOUT_S = 2.0
# When stopping, the recorder keeps writing until no message has arrived for DRAIN_IDLE_S,
# but for DRAIN_MAX_S at most, since a fast publisher would never leave it idle.
DRAIN_IDLE_S = 0.05
DRAIN_MAX_S = 1.0
# The recording loop wakes at least this often to flush what is due, so a message reaches the
# disk at most --max-cache-duration plus this after it arrived.
SPIN_PERIOD_S = 0.1


def _positive_float(text: str) -> float:
    value = float(text)
    if value <= 0:
        raise ValueError('must be positive')
    return value


def _non_negative_float(text: str) -> float:
    value = float(text)
    if not value >= 0:
        raise ValueError('must be 0 or more')
    return value


def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise ValueError('must be 0 or more')
    return value


def add_arguments(parser):
    """Add the bag verbs."""
    verbs = add_verbs(parser, 'Verbs')

    sub = add_verb(verbs, 'record', record_main, 'Record ROS data to a bag')
    add_node_arguments(sub)
    sub.add_argument('topics', nargs='*', default=[], metavar='topics',
                     help='List of topics to record.')
    sub.add_argument('-a', '--all', action='store_true', help='Record all topics.')
    sub.add_argument('-e', '--regex', help='Record only topics containing provided regular '
                                           'expression. Overrides --all.')
    sub.add_argument('-x', '--exclude-regex', '--exclude',
                     help='Exclude topics containing provided regular expression. Works on top '
                          'of --all and --regex.')
    sub.add_argument('--include-hidden-topics', action='store_true',
                     help='Record also hidden topics (with --all or --regex).')
    sub.add_argument('-o', '--output', help='Destination of the bagfile to create, defaults to '
                                            'a timestamped folder in the current directory.')
    sub.add_argument('-s', '--storage', default=bag.DEFAULT_STORAGE_ID, choices=bag.STORAGE_IDS,
                     help=f'Storage identifier to be used, defaults to '
                          f'{bag.DEFAULT_STORAGE_ID!r}.')
    sub.add_argument('-b', '--max-bag-size', type=_non_negative_int, default=0, metavar='BYTES',
                     help='Maximum size in bytes before the bagfile will be split. Default: '
                          '%(default)d, recording written in single bagfile and splitting is '
                          'disabled.')
    sub.add_argument('-d', '--max-bag-duration', type=_non_negative_float, default=0.0,
                     metavar='SECONDS',
                     help='Maximum duration in seconds (of message time) before the bagfile '
                          'will be split. Default: %(default)g, recording written in single '
                          'bagfile and splitting is disabled. If both splitting by size and '
                          'duration are enabled, the bag will split at whichever threshold is '
                          'reached first.')
    sub.add_argument('--max-cache-duration', type=_non_negative_float,
                     default=bag.DEFAULT_MAX_CACHE_DURATION_S, metavar='SECONDS',
                     help='Longest time in seconds a received message is held in memory before '
                          'it is written to disk (with metadata.yaml updated): a recorder that '
                          f'is killed loses at most the messages of its last SECONDS (+ '
                          f'{SPIN_PERIOD_S:g} s). 0 writes every message at once (slow). '
                          'Default: %(default)g. (Not in rosbag2, whose --max-cache-size is in '
                          'bytes.)')
    sub.add_argument('--append', action='store_true',
                     help='If the output bag exists, continue it: repair and reindex it (as '
                          '`ros2 bag reindex` does), then record into new split files listed '
                          'in the same metadata.yaml. (Not in rosbag2, which refuses an '
                          'existing output folder.)')

    sub.add_argument('--heartbeat', default='', metavar='NAME',
                     help='Publish diagnostic_msgs/DiagnosticArray on /diagnostics every '
                          '--heartbeat-period seconds of wall time: one status named NAME, '
                          'level OK, with the number of messages recorded and the period '
                          '(values messages, heartbeat_period_s), so that a watcher '
                          'sees a dead or hung recorder. (Not in rosbag2.)')
    sub.add_argument('--heartbeat-period', type=_positive_float, default=0.05,
                     metavar='SECONDS', help='Period of --heartbeat. Default: %(default)g.')

    sub = add_verb(verbs, 'info', info_main, 'Print information about a bag to the screen')
    sub.add_argument('bag_path', help='Bag to open')

    sub = add_verb(verbs, 'reindex', reindex_main, 'Reconstruct metadata file for a bag')
    sub.add_argument('bag_path', help='Bag to open')
    sub.add_argument('-s', '--storage', default=None, choices=bag.STORAGE_IDS,
                     help='Storage implementation of bag. By default attempts to detect '
                          'automatically - use this argument to override.')

    sub = add_verb(verbs, 'play', play_main, 'Play back ROS data from a bag')
    add_node_arguments(sub)
    sub.add_argument('bag_path', help='Bag to open')
    sub.add_argument('-r', '--rate', type=_positive_float, default=1.0,
                     help='rate at which to play back messages. Valid range > 0.0.')
    sub.add_argument('--topics', nargs='+', default=[], metavar='TOPIC',
                     help='topics to replay, separated by space. If none specified, all topics '
                          'will be replayed.')
    sub.add_argument('-l', '--loop', action='store_true',
                     help='enables loop playback when playing a bagfile: it starts back at the '
                          'beginning on reaching the end and plays indefinitely.')
    sub.add_argument('--clock', type=_positive_float, nargs='?', const=DEFAULT_CLOCK_HZ,
                     default=0.0, metavar='Hz',
                     help='Publish to /clock at a specific frequency in Hz, to act as a ROS '
                          f'Time Source (default when given: {DEFAULT_CLOCK_HZ:g} Hz).')
    sub.add_argument('-d', '--delay', type=float, default=0.0, metavar='SECONDS',
                     help='Sleep duration before play (each loop), in seconds.')


class Recorder:
    """Subscribe to the selected topics as they appear and write what arrives to a bag."""

    def __init__(self, node, writer, args):
        """Select topics as ``args`` says (topics / --all / --regex / --exclude-regex)."""
        self.node = node
        self.writer = writer
        self.args = args
        self.requested = [expand_topic_name(t, node.get_name(), node.get_namespace())
                          for t in args.topics]
        self.subscribed: dict[str, object] = {}
        self.skipped: set[str] = set()
        self.timer = None
        self.message_count = 0

    def start(self):
        """Subscribe to what is already there, then keep discovering (rosbag2's polling)."""
        if self.args.heartbeat:
            self._start_heartbeat()
        self.node.get_logger().info('Listening for topics...')
        self.discover()
        self.timer = self.node.create_timer(DISCOVERY_PERIOD_S, self.discover)
        self.node.get_logger().info('Recording...')

    def discover(self):
        """Subscribe to every selected topic that has publishers and is not recorded yet."""
        selected = bag.select_topics(
            self.node.get_topic_names_and_types(), topics=self.requested,
            all_topics=self.args.all, regex=self.args.regex,
            exclude_regex=self.args.exclude_regex,
            include_hidden=self.args.include_hidden_topics)
        for topic, types in selected:
            if topic not in self.subscribed and topic not in self.skipped:
                self._subscribe(topic, types)
        only_requested = not (self.args.all or self.args.regex)
        if only_requested and self.timer is not None and set(self.requested) <= set(
                self.subscribed):
            self.node.get_logger().info(
                'All requested topics are subscribed. Stopping discovery...')
            self.timer.cancel()

    def _start_heartbeat(self):
        """--heartbeat: a status on /diagnostics every period of wall time (a steady timer)."""
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
        from rclpy.clock import Clock, ClockType
        publisher = self.node.create_publisher(DiagnosticArray, '/diagnostics', 10)

        def beat():
            status = DiagnosticStatus(
                level=DiagnosticStatus.OK, name=self.args.heartbeat,
                message=f'recording {len(self.subscribed)} topics',
                values=[KeyValue(key='messages', value=str(self.message_count)),
                        KeyValue(key='heartbeat_period_s',
                                 value=f'{self.args.heartbeat_period:g}')])
            msg = DiagnosticArray(status=[status])
            msg.header.stamp = self.node.get_clock().now().to_msg()
            publisher.publish(msg)
        # On the wall clock whatever --use-sim-time says: a hung recorder stops beating.
        self.node.create_timer(self.args.heartbeat_period, beat,
                               clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _skip(self, topic: str, reason: str):
        self.node.get_logger().warn(f"Not recording topic '{topic}': {reason}")
        self.skipped.add(topic)

    def _subscribe(self, topic: str, types: list[str]):
        if len(types) != 1:
            self._skip(topic, f"it has more than one type: [{', '.join(types)}]")
            return
        offered = [info.qos_profile for info in self.node.get_publishers_info_by_topic(topic)]
        if not offered:
            return  # subscribers only so far: wait for a publisher, to learn the QoS it offers
        try:
            msg_class = get_message(types[0])
            connection = bag.add_topic(self.writer, topic, types[0], offered)
        except LookupError as error:
            self._skip(topic, str(error))
            return
        profile, warnings = compatible_profile(offered, RECORDER_QOS)
        for warning in warnings:
            self.node.get_logger().warn(f"Topic '{topic}': {warning}")
        self.node.create_subscription(
            msg_class, topic, partial(self._write, connection), profile, raw=True)
        self.subscribed[topic] = connection
        self.node.get_logger().info(f"Subscribed to topic '{topic}'")

    def _write(self, connection, data: bytes):
        self.writer.write(connection, self.node.get_clock().now().nanoseconds, data)
        self.message_count += 1

    def run(self, executor, stop):
        """Record until ``stop`` is set, flushing what is due after every callback."""
        period = min(SPIN_PERIOD_S, self.writer.max_cache_duration) or SPIN_PERIOD_S
        while not stop.is_set():
            executor.spin_once(timeout_sec=period)
            self.writer.flush_if_due()

    def drain(self, executor):
        """Write what has already arrived (acknowledged to its publisher) before stopping."""
        if self.timer is not None:
            self.timer.cancel()
        deadline = time.monotonic() + DRAIN_MAX_S
        while time.monotonic() < deadline:
            count = self.message_count
            executor.spin_once(timeout_sec=DRAIN_IDLE_S)
            if self.message_count == count:
                return


def record_main(args) -> int:
    """Record until SIGINT / SIGTERM, then finalise the bag (metadata.yaml, storage index).

    The signals do not shut ROS down here: the recorder first writes the messages it has
    already received (a publisher may have seen them acknowledged), then closes the bag.
    """
    if not (args.all or args.regex or args.topics):
        raise CommandError('Invalid choice: Must specify topic(s), --all or --regex')
    output = args.output or bag.default_bag_name()
    with cli_node(args, name='rosbag2_recorder', signal_handlers=False) as node, \
            stop_on_signals() as stop:
        writer = bag.open_writer(
            output, args.storage, max_cache_duration=args.max_cache_duration,
            max_bag_duration=args.max_bag_duration, max_bag_size=args.max_bag_size,
            append=args.append)
        for note in writer.notes:
            node.get_logger().warn(note)
        if args.append:
            node.get_logger().info(
                f"Recording to '{writer.file_name}' in bag '{output}' (messages there before: "
                f"{writer.metadata()['message_count']})")
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        try:
            recorder = Recorder(node, writer, args)
            recorder.start()
            recorder.run(executor, stop)
            recorder.drain(executor)
        finally:
            executor.remove_node(node)
            executor.shutdown()
            writer.close()
            print(f'Recording stopped: {output}', flush=True)
    return 0


def info_main(args) -> int:
    """Print the bag's metadata the way ``ros2 bag info`` does."""
    information = bag.read_metadata(args.bag_path)
    print(bag.format_bag_info(information, bag.bag_size(args.bag_path)))
    return 0


def reindex_main(args) -> int:
    """Repair the storage files and rebuild metadata.yaml (``ros2 bag reindex``)."""
    information, notes = bag.reindex(args.bag_path, args.storage)
    for note in notes:
        print(note)
    print(f"Reindexed '{args.bag_path}': {information['message_count']} messages in "
          f"{len(information['files'])} file(s)")
    return 0


class Player:
    """Publish a bag's raw messages with their recorded QoS, timing scaled by the rate."""

    def __init__(self, node, reader, args):
        """Create one publisher per replayed topic (and /clock with ``--clock``)."""
        self.node = node
        self.reader = reader
        self.args = args
        self.connections = [c for c in reader.connections
                            if not args.topics or c.topic in args.topics]
        if not self.connections:
            raise CommandError(f"No topic to play in bag '{args.bag_path}'"
                               + (f" (asked for: {', '.join(args.topics)})" if args.topics
                                  else ''))
        self.publishers = {}
        for topic in sorted({c.topic for c in self.connections}):
            same_topic = [c for c in self.connections if c.topic == topic]
            offered = [bag.qos_from_rosbags(q) for c in same_topic
                       for q in c.ext.offered_qos_profiles]
            self.publishers[topic] = node.create_publisher(
                get_message(same_topic[0].msgtype), topic, replay_profile(offered))
        self.clock_publisher = (node.create_publisher(Clock, '/clock', CLOCK_QOS)
                                if args.clock else None)
        self.clock_period = 1.0 / args.clock if args.clock else None
        self.next_tick = time.monotonic()
        self.start_wall = time.monotonic()
        self.start_bag_ns = reader.start_time
        # Created last: close() releases it, and is only called once construction succeeded.
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(node)

    def bag_time_ns(self, wall: float) -> int:
        """Return the bag time that the wall-clock instant ``wall`` plays."""
        return self.start_bag_ns + int((wall - self.start_wall) * self.args.rate * 1e9)

    def _sleep_until(self, wall: float):
        """Wait until ``wall`` (monotonic), publishing /clock ticks on the way.

        Waiting is done by spinning, so SIGINT / SIGTERM end it at once.
        """
        while True:
            now = time.monotonic()
            if self.clock_publisher is not None and now >= self.next_tick:
                stamp = Time(nanoseconds=max(0, self.bag_time_ns(now))).to_msg()
                self.clock_publisher.publish(Clock(clock=stamp))
                self.next_tick = max(self.next_tick + self.clock_period, now)
            if now >= wall:
                return
            wake = wall if self.clock_publisher is None else min(wall, self.next_tick)
            self.executor.spin_once(timeout_sec=max(0.0, wake - now))

    def play_once(self):
        """Play the bag from start to end once."""
        self.start_wall = time.monotonic() + self.args.delay
        self._sleep_until(self.start_wall)
        for connection, timestamp, data in self.reader.messages(connections=self.connections):
            self._sleep_until(
                self.start_wall + (timestamp - self.start_bag_ns) / 1e9 / self.args.rate)
            self.publishers[connection.topic].publish(data)

    def play(self):
        """Play once, or until interrupted with ``--loop``; then let subscribers catch up."""
        self.play_once()
        while self.args.loop:
            self.play_once()
        for publisher in self.publishers.values():
            publisher.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT_S))

    def close(self):
        """Release the executor (the node itself belongs to the caller)."""
        self.executor.remove_node(self.node)
        self.executor.shutdown()


def play_main(args) -> int:
    """Replay a bag."""
    reader = bag.open_reader(args.bag_path)
    try:
        with cli_node(args, name='rosbag2_player') as node:
            player = Player(node, reader, args)
            try:
                player.play()
            finally:
                player.close()
    finally:
        reader.close()
    return 0
