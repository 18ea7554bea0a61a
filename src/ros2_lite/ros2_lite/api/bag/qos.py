"""QoS profiles between rclpy and the bag metadata (rosbags' form)."""

from rclpy.duration import Duration
from rclpy.qos import QoSDurabilityPolicy
from rclpy.qos import QoSHistoryPolicy
from rclpy.qos import QoSLivelinessPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import QoSReliabilityPolicy
from rosbags.interfaces import Qos
from rosbags.interfaces import QosDurability
from rosbags.interfaces import QosHistory
from rosbags.interfaces import QosLiveliness
from rosbags.interfaces import QosReliability
from rosbags.interfaces import QosTime


# The rclpy and rosbags QoS enums share the rmw numbering; the names map one to one.
_POLICY_PAIRS = (
    (QoSHistoryPolicy, QosHistory), (QoSReliabilityPolicy, QosReliability),
    (QoSDurabilityPolicy, QosDurability), (QoSLivelinessPolicy, QosLiveliness),
)


def _to_rosbags_policy(value, rclpy_enum, rosbags_enum):
    name = rclpy_enum(value).name
    return rosbags_enum[name] if name in rosbags_enum.__members__ else rosbags_enum.UNKNOWN


def _to_rclpy_policy(value, rclpy_enum, rosbags_enum):
    name = value.name
    return rclpy_enum[name] if name in rclpy_enum.__members__ else rclpy_enum.UNKNOWN


def _to_time(duration: Duration) -> QosTime:
    sec, nsec = divmod(duration.nanoseconds, 10**9)
    return QosTime(sec, nsec)


def qos_to_rosbags(profile: QoSProfile) -> Qos:
    """Convert an rclpy profile (as discovery reports it) to the rosbags metadata form."""
    history, reliability, durability, liveliness = (
        _to_rosbags_policy(getattr(profile, field), *pair)
        for field, pair in zip(('history', 'reliability', 'durability', 'liveliness'),
                               _POLICY_PAIRS))
    return Qos(history, profile.depth, reliability, durability, _to_time(profile.deadline),
               _to_time(profile.lifespan), liveliness,
               _to_time(profile.liveliness_lease_duration),
               profile.avoid_ros_namespace_conventions)


def qos_from_rosbags(qos: Qos) -> QoSProfile:
    """Convert a profile read from bag metadata back to rclpy."""
    history, reliability, durability, liveliness = (
        _to_rclpy_policy(getattr(qos, field), *pair)
        for field, pair in zip(('history', 'reliability', 'durability', 'liveliness'),
                               _POLICY_PAIRS))

    def duration(time: QosTime) -> Duration:
        return Duration(seconds=time.sec, nanoseconds=time.nsec)

    return QoSProfile(
        history=history, depth=qos.depth, reliability=reliability, durability=durability,
        deadline=duration(qos.deadline), lifespan=duration(qos.lifespan), liveliness=liveliness,
        liveliness_lease_duration=duration(qos.liveliness_lease_duration),
        avoid_ros_namespace_conventions=qos.avoid_ros_namespace_conventions)
