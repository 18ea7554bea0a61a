"""Deadline loops: wait for a condition, for graph discovery, for matching endpoints.

Discovery usually takes ~50 ms here but has outliers of seconds, so nothing waits a fixed time:
every wait polls a condition until it holds or a deadline passes.
"""
import os
import time
from typing import Mapping, Optional


def wait_for(predicate, timeout_s: float, poll_s: float = 0.01):
    """Call ``predicate()`` until it returns a truthy value or ``timeout_s`` has passed.

    Returns that truthy value, or the last (falsy) value on timeout, so that
    ``assert wait_for(...)`` reads naturally and a found object can be used directly.
    The predicate is always called at least once, and once more at the deadline.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        result = predicate()
        if result:
            return result
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return result
        time.sleep(min(poll_s, remaining))


def spin_for(node, timeout_s: float):
    """Process the node's work for up to ``timeout_s``, or sleep if another executor owns it.

    Spinning a node that an executor in another thread spins would steal it from that executor,
    so such a node is left alone: its graph counts are updated by the middleware anyway.
    Raises ``ExternalShutdownException`` once the context is shut down (SIGINT / SIGTERM), so a
    wait is interrupted by Ctrl+C.
    """
    if node.executor is None:
        import rclpy  # imported here so that processes/wait_for stay usable without rclpy
        rclpy.spin_once(node, timeout_sec=timeout_s)
    else:
        time.sleep(timeout_s)


def _wait_for_count(node, count_fn, count: int, timeout_s: float, poll_s: float) -> bool:
    def enough():
        spin_for(node, poll_s)
        return count_fn() >= count
    return bool(wait_for(enough, timeout_s, poll_s=0.0))


def wait_for_publishers(node, topic: str, count: int, timeout_s: float,
                        poll_s: float = 0.01) -> bool:
    """Spin ``node`` until ``topic`` has at least ``count`` publishers; False on timeout."""
    return _wait_for_count(node, lambda: node.count_publishers(topic), count, timeout_s, poll_s)


def wait_for_subscribers(node, topic: str, count: int, timeout_s: float,
                         poll_s: float = 0.01) -> bool:
    """Spin ``node`` until ``topic`` has at least ``count`` subscribers; False on timeout."""
    return _wait_for_count(node, lambda: node.count_subscribers(topic), count, timeout_s, poll_s)


def topic_types(node, topic: str) -> list[str]:
    """Return the types the graph currently knows for the fully qualified ``topic``."""
    for name, types in node.get_topic_names_and_types():
        if name == topic:
            return list(types)
    return []


def wait_for_topic(node, topic: str, timeout_s: float, poll_s: float = 0.01) -> list[str]:
    """Spin ``node`` until ``topic`` appears in the graph; return its types ([] on timeout)."""
    def types():
        spin_for(node, poll_s)
        return topic_types(node, topic)
    return wait_for(types, timeout_s, poll_s=0.0)


def fully_qualified_node_names(names_and_namespaces, include_hidden: bool = False) -> list[str]:
    """Return sorted ``/namespace/name`` strings of ``(name, namespace)`` pairs.

    Names starting with '_' are hidden (as are the CLI's own nodes) unless ``include_hidden``.
    """
    return sorted(
        namespace.rstrip('/') + '/' + name for name, namespace in names_and_namespaces
        if include_hidden or not name.startswith('_'))


#: rmw's node name for an endpoint whose participant's node info has not arrived yet.
UNKNOWN_NODE_NAME = '_NODE_NAME_UNKNOWN_'
#: A graph that has not changed for this long is taken as settled [s] (see settled_graph).
SETTLE_S = 0.5
#: Fast DDS's participant announcement period without a profile that sets one [s].
DEFAULT_ANNOUNCEMENT_S = 3.0
#: Spin at least the peers' announcement period plus this [s] (:func:`discovery_min_s`): a
#: running participant that has heard our announcement tells us about itself only at its
#: next periodic one, so a newcomer learns the graph over up to a period and a bit (measured
#: here: first seen after 0.2 to 3.5 s with Fast DDS's 3 s, within 1.7 s with the project's
#: 0.5 s), and a graph that merely looks quiet before that can still be missing nodes.
DISCOVERY_MARGIN_S = 1.2


def announcement_period_s(env: Optional[Mapping[str, str]] = None) -> float:
    """The participant announcement period of the Fast DDS profile in force [s].

    Read from the ``leaseAnnouncement`` of the default participant profile in the file
    ``FASTRTPS_DEFAULT_PROFILES_FILE`` names; Fast DDS's default when there is none, or it
    cannot be read. The line's processes all run with the same profile
    (ros2_lite.api.ament.ros_environment), so a tool's own period is its peers'.
    """
    import xml.etree.ElementTree as ET
    path = (os.environ if env is None else env).get('FASTRTPS_DEFAULT_PROFILES_FILE')
    if not path:
        return DEFAULT_ANNOUNCEMENT_S
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError):
        return DEFAULT_ANNOUNCEMENT_S
    for element in root.iter():
        if element.tag.rsplit('}', 1)[-1] != 'participant':
            continue
        if element.get('is_default_profile') != 'true':
            continue
        for lease in element.iter():
            if lease.tag.rsplit('}', 1)[-1] == 'leaseAnnouncement':
                parts = {child.tag.rsplit('}', 1)[-1]: child.text for child in lease}
                try:
                    return float(parts.get('sec') or 0) + float(parts.get('nanosec') or 0) * 1e-9
                except ValueError:
                    return DEFAULT_ANNOUNCEMENT_S
    return DEFAULT_ANNOUNCEMENT_S


def discovery_min_s(env: Optional[Mapping[str, str]] = None) -> float:
    """How long a graph verb spins at least [s]: announcement period + DISCOVERY_MARGIN_S."""
    return announcement_period_s(env) + DISCOVERY_MARGIN_S


def graph_snapshot(node) -> tuple:
    """What the graph verbs report, as comparable data: nodes, topics, every endpoint.

    Endpoints are ``(kind, topic, node namespace, node name)`` for every publisher ('P') and
    subscription ('S') of every topic, so a count or a node name that changes shows.
    """
    topics = sorted((name, tuple(types)) for name, types in node.get_topic_names_and_types())
    endpoints = []
    for name, _ in topics:
        for kind, infos in (('P', node.get_publishers_info_by_topic(name)),
                            ('S', node.get_subscriptions_info_by_topic(name))):
            endpoints.extend((kind, name, info.node_namespace, info.node_name)
                             for info in infos)
    return (tuple(sorted(node.get_node_names_and_namespaces())), tuple(topics),
            tuple(sorted(endpoints)))


def has_unknown_endpoints(snapshot) -> bool:
    """Some endpoint's node is not known yet (its participant's node info is still due)."""
    return any(endpoint[3] == UNKNOWN_NODE_NAME for endpoint in snapshot[2])


def settled_graph(node, timeout_s: float, settle_s: float = SETTLE_S,
                  min_s: Optional[float] = None, poll_s: float = 0.05, clock=time.monotonic):
    """Spin ``node`` until the graph has settled; return its :func:`graph_snapshot`.

    Settled: at least ``min_s`` after the start (every running participant has announced
    itself by then; default :func:`discovery_min_s`), unchanged for ``settle_s`` and every
    endpoint's node known. DDS discovery announces a participant, then its endpoints, then
    (on ``ros_discovery_info``) which node owns each, so a fresh process first sees nodes
    without endpoints, then endpoints without node names (``_NODE_NAME_UNKNOWN_``); counting
    before that is what made ``topic info`` report 0 publishers. Returns the last snapshot at
    ``timeout_s`` if the graph never settles (a graph that keeps changing, e.g. nodes
    starting).
    """
    if min_s is None:
        min_s = discovery_min_s()
    start = clock()
    last, since = None, start
    while True:
        spin_for(node, poll_s)
        snapshot = graph_snapshot(node)
        now = clock()
        if snapshot != last:
            last, since = snapshot, now
        elif (now - since >= settle_s and now - start >= min_s
              and not has_unknown_endpoints(snapshot)):
            return snapshot
        if now - start >= timeout_s:
            return snapshot
