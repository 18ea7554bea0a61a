"""QoS profiles from command-line keys, and profiles that match what publishers offer.

``compatible_profile`` is the one rule behind ``topic echo``, ``bag record`` and ``bag play``
(ros2cli's ``choose_qos``, rosbag2's ``adapt_request_to_offers``): request RELIABLE only if every
publisher offers it, TRANSIENT_LOCAL only if every publisher offers it, so that the endpoint
matches all of them and still receives a latched (transient local) message.
"""
from rclpy.duration import Duration
from rclpy.qos import QoSDurabilityPolicy
from rclpy.qos import QoSHistoryPolicy
from rclpy.qos import QoSLivelinessPolicy
from rclpy.qos import QoSPresetProfiles
from rclpy.qos import QoSProfile
from rclpy.qos import QoSReliabilityPolicy

DEFAULT_DEPTH = 10


def copy_profile(profile: QoSProfile, **changes) -> QoSProfile:
    """Return a new profile equal to ``profile`` but for ``changes`` (presets stay untouched)."""
    fields = {
        'history': profile.history, 'depth': profile.depth,
        'reliability': profile.reliability, 'durability': profile.durability,
        'lifespan': profile.lifespan, 'deadline': profile.deadline,
        'liveliness': profile.liveliness,
        'liveliness_lease_duration': profile.liveliness_lease_duration,
        'avoid_ros_namespace_conventions': profile.avoid_ros_namespace_conventions,
    }
    fields.update(changes)
    return QoSProfile(**fields)


def apply_short_keys(
    profile: QoSProfile, *, reliability: str | None = None, durability: str | None = None,
    depth: int | None = None, history: str | None = None, liveliness: str | None = None,
    liveliness_lease_duration_s: float | None = None,
) -> QoSProfile:
    """Return a copy of ``profile`` with the policies given by ros2cli's short keys changed.

    :raises ValueError: for an unknown policy name.
    """
    changes = {}
    if history:
        changes['history'] = _policy(QoSHistoryPolicy, history)
    if reliability:
        changes['reliability'] = _policy(QoSReliabilityPolicy, reliability)
    if durability:
        changes['durability'] = _policy(QoSDurabilityPolicy, durability)
    if liveliness:
        changes['liveliness'] = _policy(QoSLivelinessPolicy, liveliness)
    if liveliness_lease_duration_s is not None and liveliness_lease_duration_s >= 0:
        changes['liveliness_lease_duration'] = Duration(
            nanoseconds=int(liveliness_lease_duration_s * 1e9))
    if depth is not None and depth >= 0:
        changes['depth'] = depth
    # A latched message needs room in the history: depth 0 would keep nothing for late joiners.
    if (changes.get('durability', profile.durability) == QoSDurabilityPolicy.TRANSIENT_LOCAL
            and changes.get('depth', profile.depth) == 0):
        changes['depth'] = 1
    return copy_profile(profile, **changes)


def _policy(enum, key):
    try:
        return enum.get_from_short_key(key)
    except KeyError:
        raise ValueError(
            f"Unknown QoS {enum.__name__} '{key}' (one of: {', '.join(enum.short_keys())})"
        ) from None


def profile_from_short_keys(preset: str = 'default', **keys) -> QoSProfile:
    """Build a profile from a preset name (``default``, ``sensor_data``, ...) and overrides.

    ``keys`` are those of :func:`apply_short_keys`.

    :raises ValueError: for an unknown preset or policy name.
    """
    return apply_short_keys(_policy(QoSPresetProfiles, preset), **keys)


def compatible_profile(offered, base: QoSProfile, *, adapt_reliability: bool = True,
                       adapt_durability: bool = True) -> tuple[QoSProfile, list[str]]:
    """Return ``base`` adapted to match every profile in ``offered``, and warnings to show.

    A policy is left as in ``base`` when its ``adapt_*`` flag is False (the user chose it), and
    both are when nothing is offered.
    """
    offered = list(offered)
    changes, warnings = {}, []
    reliable = sum(p.reliability == QoSReliabilityPolicy.RELIABLE for p in offered)
    latched = sum(p.durability == QoSDurabilityPolicy.TRANSIENT_LOCAL for p in offered)
    if offered and adapt_reliability:
        if reliable == len(offered):
            changes['reliability'] = QoSReliabilityPolicy.RELIABLE
        else:
            changes['reliability'] = QoSReliabilityPolicy.BEST_EFFORT
            if reliable:
                warnings.append(
                    'Some, but not all, publishers are offering QoSReliabilityPolicy.RELIABLE. '
                    'Falling back to QoSReliabilityPolicy.BEST_EFFORT as it will connect to '
                    'all publishers')
    if offered and adapt_durability:
        if latched == len(offered):
            changes['durability'] = QoSDurabilityPolicy.TRANSIENT_LOCAL
        else:
            changes['durability'] = QoSDurabilityPolicy.VOLATILE
            if latched:
                warnings.append(
                    'Some, but not all, publishers are offering '
                    'QoSDurabilityPolicy.TRANSIENT_LOCAL. Falling back to '
                    'QoSDurabilityPolicy.VOLATILE as it will connect to all publishers')
    return copy_profile(base, **changes), warnings


def replay_profile(recorded) -> QoSProfile:
    """Return the publisher profile for replaying a topic recorded with ``recorded`` offers.

    Discovery does not tell history and depth (recorded as unknown / 0), so the replaying
    publisher keeps the last ``DEFAULT_DEPTH`` samples, or the largest depth recorded.
    """
    recorded = list(recorded)
    depth = max([p.depth for p in recorded if p.depth > 0] or [DEFAULT_DEPTH])
    base = QoSProfile(history=QoSHistoryPolicy.KEEP_LAST, depth=depth)
    if recorded:
        # Deadline, lifespan and liveliness are replayed as offered by the first publisher.
        first = recorded[0]
        base = copy_profile(base, deadline=first.deadline, lifespan=first.lifespan,
                            liveliness=first.liveliness,
                            liveliness_lease_duration=first.liveliness_lease_duration)
    profile, _ = compatible_profile(recorded, base)
    return profile


def add_qos_arguments(parser, entity: str, default_preset: str):
    """Add ros2cli's ``--qos-*`` options; ``entity`` is 'publish' or 'subscribe'."""
    parser.add_argument(
        '--qos-profile', choices=QoSPresetProfiles.short_keys(), default=default_preset,
        help=f'Quality of service preset profile to {entity} with (default: {default_preset})')
    parser.add_argument(
        '--qos-depth', metavar='N', type=int,
        help=f'Queue size setting to {entity} with (overrides depth value of --qos-profile)')
    parser.add_argument(
        '--qos-history', choices=QoSHistoryPolicy.short_keys(),
        help=f'History of samples setting to {entity} with (overrides --qos-profile)')
    parser.add_argument(
        '--qos-reliability', choices=QoSReliabilityPolicy.short_keys(),
        help=f'Quality of service reliability setting to {entity} with (overrides '
             '--qos-profile; default: compatible profile with running endpoints)')
    parser.add_argument(
        '--qos-durability', choices=QoSDurabilityPolicy.short_keys(),
        help=f'Quality of service durability setting to {entity} with (overrides '
             '--qos-profile; default: compatible profile with running endpoints)')


def choose_qos(args, offered) -> tuple[QoSProfile, list[str]]:
    """Return the subscription profile for ``args`` and the warnings to show.

    The ``--qos-profile`` preset is adapted to the ``offered`` profiles of the publishers in the
    graph (ros2cli's ``choose_qos``), then the policies given with ``--qos-*`` override it.
    Unlike ros2cli, one explicit option does not switch off the adaptation of the others, so
    ``--qos-durability transient_local`` alone also keeps a reliable publisher reliable.
    """
    offered = list(offered)
    adapted, warnings = compatible_profile(
        offered, profile_from_short_keys(args.qos_profile),
        adapt_reliability=args.qos_reliability is None,
        adapt_durability=args.qos_durability is None)
    profile = apply_short_keys(
        adapted, reliability=args.qos_reliability, durability=args.qos_durability,
        depth=args.qos_depth, history=args.qos_history)
    # DDS hands latched (historical) samples to reliable readers only: asking for
    # transient_local on a best-effort preset (sensor_data) would never receive them.
    if (profile.durability == QoSDurabilityPolicy.TRANSIENT_LOCAL and not offered
            and args.qos_reliability is None):
        profile.reliability = QoSReliabilityPolicy.RELIABLE
    return profile, warnings


def profile_from_args(args) -> QoSProfile:
    """Return the publisher profile that ``--qos-profile`` and the ``--qos-*`` options give."""
    return profile_from_short_keys(
        args.qos_profile, reliability=args.qos_reliability, durability=args.qos_durability,
        depth=args.qos_depth, history=args.qos_history)
