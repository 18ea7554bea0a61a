"""rosbag2 bags through ``rosbags``: QoS conversion, writers, readers and ``bag info`` text.

Bags are genuine rosbag2 directories (``metadata.yaml`` + one MCAP or sqlite3 file), format
version 9 as written by Jazzy's rosbag2 (QoS profiles as a YAML list with policy names). Messages
are stored as the CDR bytes received from the middleware, and their type definitions as rosbag2
stores them, from the installed interface files (see :mod:`.interfaces`).
"""
from datetime import datetime
import os
import re

from rclpy.duration import Duration
from rclpy.qos import QoSDurabilityPolicy
from rclpy.qos import QoSHistoryPolicy
from rclpy.qos import QoSLivelinessPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import QoSReliabilityPolicy
from rclpy.topic_or_service_is_hidden import topic_or_service_is_hidden
from rosbags.interfaces import Qos
from rosbags.interfaces import QosDurability
from rosbags.interfaces import QosHistory
from rosbags.interfaces import QosLiveliness
from rosbags.interfaces import QosReliability
from rosbags.interfaces import QosTime
from rosbags.rosbag2 import Reader
from rosbags.rosbag2 import ReaderError
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer
from rosbags.rosbag2 import WriterError
from rosbags.typesys import get_types_from_idl
from rosbags.typesys import get_types_from_msg
from rosbags.typesys import get_typestore
from rosbags.typesys import Stores
import yaml

from . import interfaces

BAG_FORMAT_VERSION = 9
STORAGE_IDS = ('mcap', 'sqlite3')
DEFAULT_STORAGE_ID = 'mcap'
_STORAGE_PLUGINS = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}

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


def default_bag_name(now: datetime | None = None) -> str:
    """Return rosbag2's default output name, ``rosbag2_YYYY_MM_DD-HH_MM_SS``."""
    return (now or datetime.now()).strftime('rosbag2_%Y_%m_%d-%H_%M_%S')


def open_writer(path: str, storage_id: str = DEFAULT_STORAGE_ID) -> Writer:
    """Create and open a bag for writing at ``path`` (which must not exist yet).

    :raises ValueError: for an unknown storage id or an existing output folder.
    """
    if storage_id not in _STORAGE_PLUGINS:
        raise ValueError(
            f"Unknown storage id '{storage_id}' (one of: {', '.join(STORAGE_IDS)})")
    if os.path.exists(path):
        raise ValueError(f"Output folder '{path}' already exists.")
    writer = Writer(path, version=BAG_FORMAT_VERSION, storage_plugin=_STORAGE_PLUGINS[storage_id])
    try:
        writer.open()
    except WriterError as error:
        raise ValueError(str(error)) from None
    return writer


def _definition_hash(encoding: str, text: str, type_name: str) -> str:
    """Compute the RIHS01 hash from a definition when no ``.json`` file provides it."""
    if encoding == 'ros2msg':
        types = get_types_from_msg(text, type_name)
    else:
        types = {}
        for section in text.split('=' * 80 + '\n')[1:]:
            types.update(get_types_from_idl(section.split('\n', 1)[1]))
    store = get_typestore(Stores.EMPTY)
    store.register(types)
    return store.hash_rihs01(type_name)


def add_topic(writer: Writer, topic: str, type_name: str, offered_qos):
    """Add a topic (connection) to ``writer`` with its definition and the offered QoS profiles.

    :raises LookupError: when the type's definition is not installed.
    """
    encoding, text = interfaces.message_definition(type_name)
    type_hash = interfaces.type_hash(type_name) or _definition_hash(encoding, text, type_name)
    return writer.add_connection(
        topic, interfaces.full_type_name(type_name), msgdef=text, rihs01=type_hash,
        serialization_format='cdr', offered_qos_profiles=[qos_to_rosbags(q) for q in offered_qos])


def select_topics(names_and_types, *, topics=(), all_topics=False, regex=None,
                  exclude_regex=None, include_hidden=False):
    """Return the ``(name, types)`` pairs that ``ros2 bag record`` should record.

    Topics named explicitly are always selected; ``all_topics`` and ``regex`` add the others,
    hidden ones only with ``include_hidden``; ``exclude_regex`` removes from the latter two.
    """
    selected = []
    for name, types in names_and_types:
        if name in topics:
            selected.append((name, types))
            continue
        if topic_or_service_is_hidden(name) and not include_hidden:
            continue
        wanted = all_topics or (regex is not None and re.search(regex, name))
        if wanted and not (exclude_regex is not None and re.search(exclude_regex, name)):
            selected.append((name, types))
    return selected


def open_reader(path: str) -> Reader:
    """Open the bag at ``path`` for reading.

    :raises ValueError: one line saying why the bag cannot be opened.
    """
    if not os.path.exists(path):
        raise ValueError(f"Bag '{path}' does not exist")
    try:
        reader = Reader(path)
        reader.open()
    except (ReaderError, OSError) as error:
        raise ValueError(f"Cannot open bag '{path}': {error}") from None
    return reader


def read_metadata(path: str) -> dict:
    """Return the ``rosbag2_bagfile_information`` mapping of a bag's ``metadata.yaml``.

    :raises ValueError: when the bag or its metadata is missing or malformed.
    """
    metadata_path = os.path.join(path, 'metadata.yaml')
    if not os.path.isdir(path):
        raise ValueError(f"Bag '{path}' does not exist")
    if not os.path.isfile(metadata_path):
        raise ValueError(f"Bag '{path}' has no metadata.yaml")
    try:
        with open(metadata_path, encoding='utf-8') as metadata_file:
            information = yaml.safe_load(metadata_file)['rosbag2_bagfile_information']
    except (yaml.YAMLError, KeyError, TypeError) as error:
        raise ValueError(f"Malformed metadata in bag '{path}': {error}") from None
    return information


def bag_size(path: str) -> int:
    """Return the total size in bytes of the files in the bag directory."""
    return sum(entry.stat().st_size for entry in os.scandir(path) if entry.is_file())


def _format_seconds(nanoseconds: int) -> str:
    milliseconds = nanoseconds // 10**6
    return f'{milliseconds // 1000}.{milliseconds % 1000:03d}'


def _format_time_point(nanoseconds: int) -> str:
    # rosbag2 prints local time: "Mon dd YYYY HH:MM:SS.mmm (seconds.mmm)"
    moment = datetime.fromtimestamp(nanoseconds // 10**9)
    return (f"{moment.strftime('%b %e %Y %H:%M:%S')}.{nanoseconds // 10**6 % 1000:03d} "
            f'({_format_seconds(nanoseconds)})')


def _format_size(size: float) -> str:
    units = ('B', 'KiB', 'MiB', 'GiB', 'TiB')
    index = 0
    while size >= 1024 and index < len(units) - 1:
        size /= 1024
        index += 1
    return f'{size:.0f} {units[index]}' if index == 0 else f'{size:.1f} {units[index]}'


def format_bag_info(information: dict, size_bytes: int) -> str:
    """Return the text of ``ros2 bag info`` (rosbag2's format_bag_meta_data) for metadata."""
    indent = ' ' * 19  # the longest label, "Topic information: ", sets the column
    start = information['starting_time']['nanoseconds_since_epoch']
    duration = information['duration']['nanoseconds']
    if information['message_count'] == 0:
        start = duration = 0  # an empty bag has no start; rosbags stores the max. timestamp
    files = information.get('relative_file_paths') or ['']
    topics = [
        'Topic: {name} | Type: {type} | Count: {count} | Serialization Format: {fmt}'.format(
            name=t['topic_metadata']['name'], type=t['topic_metadata']['type'],
            count=t['message_count'], fmt=t['topic_metadata']['serialization_format'])
        for t in information.get('topics_with_message_count', [])
    ] or ['']
    lines = [
        '',
        'Files:             ' + f'\n{indent}'.join(files),
        'Bag size:          ' + _format_size(size_bytes),
        'Storage id:        ' + information['storage_identifier'],
        'ROS Distro:        ' + (information.get('ros_distro') or 'unknown'),
        'Duration:          ' + _format_seconds(duration) + 's',
        'Start:             ' + _format_time_point(start),
        'End:               ' + _format_time_point(start + duration),
        'Messages:          ' + str(information['message_count']),
        'Topic information: ' + f'\n{indent}'.join(topics),
    ]
    return '\n'.join(lines)
