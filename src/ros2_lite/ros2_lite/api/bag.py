"""rosbag2 bags: QoS conversion, a writer that survives its process, repair, readers, info.

Bags are genuine rosbag2 directories: ``metadata.yaml`` and storage files ``<name>_<N>.mcap`` or
``<name>_<N>.db3`` (rosbag2's split naming), format version 9 as written by Jazzy's rosbag2 (QoS
profiles as a YAML list with policy names). Messages are stored as the CDR bytes received from
the middleware, and their type definitions as rosbag2 stores them, from the installed interface
files (see :mod:`.interfaces`). Readers are rosbags'.

A recorder may die at any moment (SIGKILL, a crash), so :class:`BagWriter` holds a message in
memory for at most ``max_cache_duration`` seconds. Each flush leaves storage that is complete on
its own: an MCAP file gets one more chunk and a new summary and footer (see :class:`_McapFile`),
an sqlite3 file a commit. ``metadata.yaml`` is then replaced (atomically) by one that covers
exactly what is on disk, so a dead recorder leaves a readable bag that lacks only its last
``max_cache_duration`` seconds. :func:`reindex` (``ros2 bag reindex``) rebuilds ``metadata.yaml``
from the storage files and repairs an MCAP file cut off in the middle of a write; a writer with
``append=True`` adds new split files to an existing bag, under one ``metadata.yaml``.
"""
from datetime import datetime
import fcntl
import os
from pathlib import Path
import re
import sqlite3
import struct
import time
import zlib

from rclpy.duration import Duration
from rclpy.qos import QoSDurabilityPolicy
from rclpy.qos import QoSHistoryPolicy
from rclpy.qos import QoSLivelinessPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import QoSReliabilityPolicy
from rclpy.topic_or_service_is_hidden import topic_or_service_is_hidden
from rosbags.interfaces import Connection
from rosbags.interfaces import ConnectionExtRosbag2
from rosbags.interfaces import MessageDefinition
from rosbags.interfaces import MessageDefinitionFormat
from rosbags.interfaces import Qos
from rosbags.interfaces import QosDurability
from rosbags.interfaces import QosHistory
from rosbags.interfaces import QosLiveliness
from rosbags.interfaces import QosReliability
from rosbags.interfaces import QosTime
from rosbags.rosbag2 import Reader
from rosbags.rosbag2 import ReaderError
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.rosbag2.storage_mcap import decompress as mcap_decompress
from rosbags.rosbag2.storage_mcap import McapReader
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer
from rosbags.typesys import get_types_from_idl
from rosbags.typesys import get_types_from_msg
from rosbags.typesys import get_typestore
from rosbags.typesys import Stores
import yaml

from . import interfaces

BAG_FORMAT_VERSION = 9
STORAGE_IDS = ('mcap', 'sqlite3')
DEFAULT_STORAGE_ID = 'mcap'
_EXTENSIONS = {'mcap': '.mcap', 'sqlite3': '.db3'}
# A received message reaches the disk within this many seconds. Each MCAP flush rewrites the
# file's summary (which grows by ~200 bytes per flush), so a flush per message would be slow; a
# few seconds bound the loss and keep that cost small.
DEFAULT_MAX_CACHE_DURATION_S = 2.0
# Written by rosbags before this writer existed; kept so that all bags here say the same.
ROS_DISTRO = 'rosbags'
_NO_TIME = 2**63 - 1  # rosbags' (and so these bags') starting time of an empty bag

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


# ---------------------------------------------------------------- MCAP framing (mcap.dev/spec)

_MCAP_MAGIC = b'\x89MCAP0\r\n'
_MCAP_PROFILE = 'ros2'
_MCAP_LIBRARY = 'ros2_lite'
_OP_HEADER = 0x01
_OP_FOOTER = 0x02
_OP_SCHEMA = 0x03
_OP_CHANNEL = 0x04
_OP_MESSAGE = 0x05
_OP_CHUNK = 0x06
_OP_MESSAGE_INDEX = 0x07
_OP_CHUNK_INDEX = 0x08
_OP_STATISTICS = 0x0B
_OP_SUMMARY_OFFSET = 0x0E
_OP_DATA_END = 0x0F
_RECORD_HEAD = 9  # opcode (1) and length (8)


def _u16(value: int) -> bytes:
    return struct.pack('<H', value)


def _u32(value: int) -> bytes:
    return struct.pack('<I', value)


def _u64(value: int) -> bytes:
    return struct.pack('<Q', value)


def _mcap_bytes(data: bytes) -> bytes:
    return _u32(len(data)) + data


def _mcap_string(text: str) -> bytes:
    return _mcap_bytes(text.encode())


def _mcap_record(opcode: int, body: bytes) -> bytes:
    return bytes((opcode,)) + _u64(len(body)) + body


def _write_all(fd: int, data: bytes, offset: int):
    view = memoryview(data)
    while view:
        written = os.pwrite(fd, view, offset)
        view, offset = view[written:], offset + written


class _McapFile:
    """One MCAP file that is a complete, indexed MCAP file again after every :meth:`flush`.

    rosbags' own MCAP writer cannot be used for a recorder that may die: it keeps messages in
    one chunk of up to 1 MiB, writes through a buffered file, writes the summary and footer
    (without which its reader refuses the file) only at close, and names the file after the
    directory. Here messages collect in memory; a flush writes them as one chunk with its
    message indexes where the previous summary began, then a new summary (schemas, channels,
    all chunk indexes, statistics) and footer. The old summary is cut off before that write, so
    a process killed in the middle of a flush leaves a file without footer, which
    :func:`reindex` repairs, never one whose old footer points into new data.
    """

    def __init__(self, path: str):
        """Create the file (which must not exist); nothing is written before :meth:`flush`."""
        self.path = path
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._data_end = 0  # file offset where the data section's next record goes
        self._unwritten = bytearray(_MCAP_MAGIC + _mcap_record(
            _OP_HEADER, _mcap_string(_MCAP_PROFILE) + _mcap_string(_MCAP_LIBRARY)))
        self._schemas: dict[tuple, int] = {}  # (name, encoding, data) -> schema id
        self._schema_records = bytearray()
        self._channel_records = bytearray()
        self._chunk_indexes = bytearray()
        self._chunk_count = 0
        self._counts: dict[int, int] = {}  # channel id -> messages in written chunks
        self._start, self._end = _NO_TIME, 0
        self._chunk = bytearray()
        self._chunk_index: dict[int, list[tuple[int, int]]] = {}
        self._chunk_start, self._chunk_end = _NO_TIME, 0

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Return the id of this schema in the file, adding it if it is new."""
        key = (name, encoding, data)
        if key not in self._schemas:
            self._schemas[key] = len(self._schemas) + 1
            record = _mcap_record(_OP_SCHEMA, _u16(self._schemas[key]) + _mcap_string(name)
                                  + _mcap_string(encoding) + _mcap_bytes(data))
            self._schema_records += record
            self._unwritten += record
        return self._schemas[key]

    def add_channel(self, channel_id: int, schema_id: int, topic: str, encoding: str,
                    metadata: dict[str, str]):
        """Add a channel (one per connection; ids are the connections' ids)."""
        pairs = b''.join(_mcap_string(k) + _mcap_string(v) for k, v in metadata.items())
        record = _mcap_record(_OP_CHANNEL, _u16(channel_id) + _u16(schema_id)
                              + _mcap_string(topic) + _mcap_string(encoding) + _mcap_bytes(pairs))
        self._channel_records += record
        self._unwritten += record
        self._counts.setdefault(channel_id, 0)

    def add_connection(self, connection: Connection, qos_text: str):
        """Add a connection's schema and channel, with rosbag2's channel metadata."""
        encoding = ('ros2idl' if connection.msgdef.format == MessageDefinitionFormat.IDL
                    else 'ros2msg')
        schema_id = self.add_schema(connection.msgtype, encoding, connection.msgdef.data.encode())
        self.add_channel(connection.id, schema_id, connection.topic,
                         connection.ext.serialization_format,
                         {'offered_qos_profiles': qos_text,
                          'topic_type_hash': connection.digest})

    def write(self, channel_id: int, timestamp: int, data: bytes,
              publish_time: int | None = None):
        """Add a message to the pending chunk."""
        self._chunk_index.setdefault(channel_id, []).append((timestamp, len(self._chunk)))
        self._chunk += _mcap_record(_OP_MESSAGE, _u16(channel_id) + _u32(0) + _u64(timestamp)
                                    + _u64(timestamp if publish_time is None else publish_time)
                                    + bytes(data))
        self._chunk_start = min(self._chunk_start, timestamp)
        self._chunk_end = max(self._chunk_end, timestamp)

    def size(self) -> int:
        """Bytes in the file's data section, written or pending (the summary not counted)."""
        return self._data_end + len(self._unwritten) + len(self._chunk)

    def _close_chunk(self):
        """Move the pending chunk and its message indexes to the unwritten data."""
        records = bytes(self._chunk)
        chunk_offset = self._data_end + len(self._unwritten)
        chunk = _mcap_record(_OP_CHUNK, _u64(self._chunk_start) + _u64(self._chunk_end)
                             + _u64(len(records)) + _u32(zlib.crc32(records))
                             + _mcap_string('') + _u64(len(records)) + records)
        indexes, offsets = bytearray(), bytearray()
        for channel_id, entries in sorted(self._chunk_index.items()):
            offsets += _u16(channel_id) + _u64(chunk_offset + len(chunk) + len(indexes))
            entries.sort()
            indexes += _mcap_record(_OP_MESSAGE_INDEX, _u16(channel_id) + _u32(16 * len(entries))
                                    + b''.join(_u64(t) + _u64(o) for t, o in entries))
            self._counts[channel_id] = self._counts.get(channel_id, 0) + len(entries)
        self._chunk_indexes += _mcap_record(
            _OP_CHUNK_INDEX, _u64(self._chunk_start) + _u64(self._chunk_end) + _u64(chunk_offset)
            + _u64(len(chunk)) + _mcap_bytes(bytes(offsets)) + _u64(len(indexes))
            + _mcap_string('') + _u64(len(records)) + _u64(len(records)))
        self._chunk_count += 1
        self._start, self._end = min(self._start, self._chunk_start), max(self._end,
                                                                          self._chunk_end)
        self._unwritten += chunk + indexes
        self._chunk, self._chunk_index = bytearray(), {}
        self._chunk_start, self._chunk_end = _NO_TIME, 0

    def _summary(self, summary_start: int) -> bytes:
        """The summary section at ``summary_start``, its offsets, and the footer."""
        message_count = sum(self._counts.values())
        counts = b''.join(_u16(c) + _u64(n) for c, n in sorted(self._counts.items()))
        statistics = _mcap_record(
            _OP_STATISTICS, _u64(message_count) + _u16(len(self._schemas))
            + _u32(len(self._counts)) + _u32(0) + _u32(0) + _u32(self._chunk_count)
            + _u64(self._start if message_count else 0) + _u64(self._end)
            + _mcap_bytes(counts))
        summary, offsets = bytearray(), bytearray()
        for opcode, group in ((_OP_SCHEMA, self._schema_records),
                              (_OP_CHANNEL, self._channel_records),
                              (_OP_CHUNK_INDEX, self._chunk_indexes),
                              (_OP_STATISTICS, statistics)):
            if group:
                offsets += _mcap_record(_OP_SUMMARY_OFFSET, bytes((opcode,))
                                        + _u64(summary_start + len(summary)) + _u64(len(group)))
                summary += group
        footer = _mcap_record(_OP_FOOTER, _u64(summary_start)
                              + _u64(summary_start + len(summary)) + _u32(0))
        return bytes(summary + offsets + footer) + _MCAP_MAGIC

    def flush(self, summary: bool = True):
        """Write the pending chunk; with ``summary``, leave a complete MCAP file behind."""
        if self._chunk:
            self._close_chunk()
        data = bytes(self._unwritten)
        blob = data
        if summary:
            blob += _mcap_record(_OP_DATA_END, _u32(0))
            blob += self._summary(self._data_end + len(blob))
        os.ftruncate(self._fd, self._data_end)  # first invalidate the old footer
        _write_all(self._fd, blob, self._data_end)
        # The data-end record and the summary are overwritten by the next flush.
        self._data_end += len(data)
        self._unwritten = bytearray()

    def close(self, metadata_text: str = ''):
        """Flush, sync and close (the bag metadata is not stored in MCAP files here)."""
        self.flush()
        os.fsync(self._fd)
        os.close(self._fd)


class _Sqlite3File(Sqlite3Writer):
    """rosbags' sqlite3 storage, at a path of its own, committing at each :meth:`flush`.

    Sqlite3Writer names its file after the bag directory and commits only at close; the
    attributes set here are the ones its methods use (rosbags is pinned).
    """

    def __init__(self, path: str):
        """Create the database file at ``path``, which must not exist."""
        if os.path.exists(path):
            raise FileExistsError(path)
        self.path = Path(path)
        # The default rollback journal, not WAL: rosbags reads with immutable=1 and would not
        # see a WAL's commits; the journal is what `reindex` rolls back after a crash.
        self.conn = sqlite3.connect(path)
        self.conn.executescript(self.SQLITE_SCHEMA)
        self.cursor = self.conn.cursor()
        self._types: set[str] = set()

    def add_connection(self, connection: Connection, qos_text: str):
        """Add the connection's type definition (once per type) and its topic row."""
        if connection.msgtype not in self._types:
            self.add_msgtype(connection)
            self._types.add(connection.msgtype)
        super().add_connection(connection, qos_text)

    def write(self, channel_id: int, timestamp: int, data: bytes):
        """Insert a message (the topic id is the connection's id)."""
        self.cursor.execute('INSERT INTO messages (topic_id, timestamp, data) VALUES(?, ?, ?)',
                            (channel_id, timestamp, data))

    def size(self) -> int:
        """Bytes in the database file (what is committed, roughly)."""
        return os.path.getsize(self.path)

    def flush(self):
        """Commit: what was written so far survives the process."""
        self.conn.commit()

    def close(self, metadata_text: str = ''):
        """Store the bag metadata in the file as rosbag2 does, commit and close."""
        super().close(BAG_FORMAT_VERSION, metadata_text)


_STORAGE_FILES = {'mcap': _McapFile, 'sqlite3': _Sqlite3File}


# ---------------------------------------------------------------- metadata


def _qos_text(profiles: list[Qos]) -> str:
    """QoS profiles as the YAML text that storage files hold (the metadata's list, dumped)."""
    return yaml.safe_dump(dump_qos_v9(profiles), default_flow_style=False,
                          sort_keys=False).strip()


def _topic_metadata(topic: str, msgtype: str, serialization_format: str, profiles: list[Qos],
                    type_hash: str) -> dict:
    return {'name': topic, 'type': msgtype, 'serialization_format': serialization_format,
            'offered_qos_profiles': dump_qos_v9(profiles), 'type_description_hash': type_hash}


def _topic_key(topic_metadata: dict) -> tuple:
    """Topics that agree in all of these are one entry of the metadata (also across files)."""
    return (topic_metadata['name'], topic_metadata['type'],
            topic_metadata['serialization_format'],
            yaml.safe_dump(topic_metadata['offered_qos_profiles']),
            topic_metadata['type_description_hash'])


class _Span:
    """How many messages, from when to when, and how many per topic key."""

    def __init__(self):
        self.count, self.start, self.end = 0, _NO_TIME, 0
        self.per_topic: dict[tuple, int] = {}

    def add(self, key: tuple, count: int, start: int, end: int):
        self.per_topic[key] = self.per_topic.get(key, 0) + count
        if count:
            self.count += count
            self.start, self.end = min(self.start, start), max(self.end, end)

    def merge(self, other: '_Span'):
        for key, count in other.per_topic.items():
            self.per_topic[key] = self.per_topic.get(key, 0) + count
        if other.count:  # an empty span's times are placeholders
            self.count += other.count
            self.start, self.end = min(self.start, other.start), max(self.end, other.end)

    def time_fields(self) -> dict:
        return {'starting_time': {'nanoseconds_since_epoch': self.start},
                'duration': {'nanoseconds': self.end - self.start if self.count else 0}}

    def file_entry(self, name: str) -> dict:
        return {'path': name, **self.time_fields(), 'message_count': self.count}


def _bag_metadata(storage_id: str, files: list[dict], span: _Span, topics: dict) -> dict:
    """The ``rosbag2_bagfile_information`` mapping, as rosbags (and rosbag2) write it."""
    times = span.time_fields()
    return {
        'version': BAG_FORMAT_VERSION,
        'storage_identifier': storage_id,
        'relative_file_paths': [entry['path'] for entry in files],
        'duration': times['duration'],
        'starting_time': times['starting_time'],
        'message_count': span.count,
        'topics_with_message_count': [
            {'topic_metadata': metadata, 'message_count': span.per_topic.get(key, 0)}
            for key, metadata in topics.items()],
        'compression_format': '',
        'compression_mode': '',
        'files': files,
        'custom_data': None,
        'ros_distro': ROS_DISTRO,
    }


def _metadata_text(information: dict, key: str | None = 'rosbag2_bagfile_information') -> str:
    """YAML of the metadata file, or with ``key=None`` of the mapping that sqlite3 files hold."""
    return yaml.safe_dump(information if key is None else {key: information},
                          default_flow_style=False, sort_keys=False)


def _write_metadata(path: str, information: dict):
    """Replace ``metadata.yaml`` at once: a reader sees the old file or the new, never half."""
    target = os.path.join(path, 'metadata.yaml')
    temporary = target + '.tmp'
    with open(temporary, 'w', encoding='utf-8') as metadata_file:
        metadata_file.write(_metadata_text(information))
    os.replace(temporary, target)


# ---------------------------------------------------------------- the bag directory

_STORAGE_NAME = re.compile(r'^(?P<stem>.*?)(?:_(?P<index>\d+))?(?P<ext>\.mcap|\.db3)$')


def _storage_files(path: str, storage_id: str | None = None) -> tuple[str | None, list[str]]:
    """Return the storage id and the storage files of a bag directory, in split order.

    Files are ordered by their split index (``name_<N>.ext``, as rosbag2's reindexer does); a
    file without one (rosbags' ``name.ext``, as earlier bags here were named) comes first.

    :raises ValueError: when both kinds are present and ``storage_id`` does not say which.
    """
    found = {sid: [] for sid in STORAGE_IDS}
    for entry in os.scandir(path):
        match = _STORAGE_NAME.match(entry.name)
        if match and entry.is_file():
            sid = next(s for s, ext in _EXTENSIONS.items() if ext == match['ext'])
            index = -1 if match['index'] is None else int(match['index'])
            found[sid].append((index, entry.name))
    if storage_id is None:
        present = [sid for sid in STORAGE_IDS if found[sid]]
        if len(present) > 1:
            raise ValueError(f"Bag '{path}' has both .mcap and .db3 files: say which storage "
                             f'with -s ({", ".join(STORAGE_IDS)})')
        storage_id = present[0] if present else None
    if storage_id is None:
        return None, []
    return storage_id, [name for _, name in sorted(found[storage_id])]


def _next_split_index(path: str, name: str) -> int:
    """The split index after every ``name_<N>`` storage file in ``path``."""
    indexes = [int(m['index']) for entry in os.scandir(path)
               if (m := _STORAGE_NAME.match(entry.name)) and m['stem'] == name and m['index']]
    return max(indexes, default=-1) + 1


class _BagLock:
    """An exclusive lock on the bag directory for as long as a writer or a repair uses it.

    ``flock`` on the directory itself: no file is added to the bag, and the kernel drops the
    lock when the process dies, even by SIGKILL, so a killed recorder never leaves it behind.
    """

    def __init__(self, path: str):
        self._fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self._fd)
            raise ValueError(f"Bag '{path}' is in use by another process (a recorder?)") from None

    def release(self):
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


class BagWriter:
    """Record a bag that stays readable whatever happens to this process.

    Messages are held in memory at most ``max_cache_duration`` seconds (``flush_if_due`` is
    called by the recorder's loop): then the storage file is flushed (see the module docstring)
    and ``metadata.yaml`` rewritten. 0 flushes after every message (slow with MCAP). A new
    split file is started when the current one holds ``max_bag_duration`` seconds of messages
    (message time) or ``max_bag_size`` bytes, as rosbag2's ``--max-bag-duration`` /
    ``--max-bag-size`` do; 0 disables either. With ``append``, an existing bag at ``path`` is
    first repaired and reindexed, then continued with new split files.
    """

    def __init__(self, path: str, storage_id: str = DEFAULT_STORAGE_ID, *,
                 max_cache_duration: float = DEFAULT_MAX_CACHE_DURATION_S,
                 max_bag_duration: float = 0.0, max_bag_size: int = 0, append: bool = False,
                 clock=time.monotonic):
        """Create (or with ``append`` continue) the bag at ``path`` and write its metadata.

        :raises ValueError: for an unknown storage id, a negative limit, an existing output
            folder (without ``append``), or a bag to append to that is in another storage or
            in use by another process.
        """
        if storage_id not in _STORAGE_FILES:
            raise ValueError(
                f"Unknown storage id '{storage_id}' (one of: {', '.join(STORAGE_IDS)})")
        if min(max_cache_duration, max_bag_duration, max_bag_size) < 0:
            raise ValueError('max_cache_duration, max_bag_duration and max_bag_size must be >= 0')
        self.path = os.fspath(path)
        self.name = os.path.basename(os.path.normpath(self.path))
        self.storage_id = storage_id
        self.max_cache_duration = max_cache_duration
        self.max_bag_duration_ns = int(max_bag_duration * 1e9)
        self.max_bag_size = max_bag_size
        self._clock = clock
        self.connections: list[Connection] = []
        self.notes: list[str] = []  # what the repair before an append found
        self._topics: dict[tuple, dict] = {}  # topic key -> topic metadata, in order
        self._keys: dict[int, tuple] = {}  # connection id -> topic key
        self._done_files: list[dict] = []  # entries of the files before the current one
        self._done = _Span()
        self._flushed, self._pending = _Span(), _Span()
        self._dirty_since: float | None = None
        self._storage = None
        if os.path.isdir(self.path) and append:
            self._lock = _BagLock(self.path)
            try:
                self._continue_bag()
            except BaseException:
                self._lock.release()
                raise
        elif os.path.exists(self.path):
            raise ValueError(f"Output folder '{self.path}' already exists.")
        else:
            os.makedirs(self.path)
            self._lock = _BagLock(self.path)
        self._open_file()
        self.flush()  # metadata.yaml from the start: an empty bag, not a directory without one

    def _continue_bag(self):
        storage_id, names = _storage_files(self.path)
        if not names:
            return  # an existing directory without a bag yet
        if storage_id != self.storage_id:
            raise ValueError(f"Bag '{self.path}' is stored as {storage_id}, not "
                             f'{self.storage_id}: append to it with -s {storage_id}')
        # A recorder killed while writing cuts its last file off, which the index check finds;
        # not reading every chunk again keeps a restart quick on a long bag.
        information, self.notes = _reindex_locked(self.path, storage_id, allow_empty=True,
                                                  verify=False)
        self._done_files = list(information['files'])
        start = information['starting_time']['nanoseconds_since_epoch']
        end = start + information['duration']['nanoseconds']
        for entry in information['topics_with_message_count']:
            key = _topic_key(entry['topic_metadata'])
            self._topics.setdefault(key, entry['topic_metadata'])
            self._done.add(key, entry['message_count'], start, end)

    def _open_file(self):
        index = _next_split_index(self.path, self.name)
        self._file_name = f'{self.name}_{index}{_EXTENSIONS[self.storage_id]}'
        self._storage = _STORAGE_FILES[self.storage_id](os.path.join(self.path, self._file_name))
        for connection in self.connections:
            self._storage.add_connection(connection,
                                         _qos_text(connection.ext.offered_qos_profiles))
        self._flushed, self._pending = _Span(), _Span()

    @property
    def file_name(self) -> str:
        """Name of the storage file being written."""
        return self._file_name

    def add_topic(self, topic: str, type_name: str, offered_qos) -> Connection:
        """Add a topic with its installed definition and the offered (rclpy) QoS profiles.

        :raises LookupError: when the type's definition is not installed.
        """
        encoding, text = interfaces.message_definition(type_name)
        type_hash = interfaces.type_hash(type_name) or _definition_hash(encoding, text, type_name)
        msgtype = interfaces.full_type_name(type_name)
        profiles = [qos_to_rosbags(q) for q in offered_qos]
        metadata = _topic_metadata(topic, msgtype, 'cdr', profiles, type_hash)
        key = _topic_key(metadata)
        if key in self._keys.values():
            raise ValueError(f"Topic '{topic}' ({msgtype}) was already added with this QoS")
        definition = MessageDefinition(
            MessageDefinitionFormat.IDL if encoding == 'ros2idl' else MessageDefinitionFormat.MSG,
            text)
        connection = Connection(
            id=len(self.connections) + 1, topic=topic, msgtype=msgtype, msgdef=definition,
            digest=type_hash, msgcount=0,
            ext=ConnectionExtRosbag2(serialization_format='cdr', offered_qos_profiles=profiles),
            owner=self)
        self._storage.add_connection(connection, _qos_text(profiles))
        self.connections.append(connection)
        self._keys[connection.id] = key
        self._topics.setdefault(key, metadata)
        self._pending.add(key, 0, 0, 0)
        self._mark_dirty()
        return connection

    def write(self, connection: Connection, timestamp: int, data: bytes):
        """Store one message (in memory until the next flush)."""
        if self._should_split(timestamp):
            self.split()
        self._storage.write(connection.id, timestamp, data)
        self._pending.add(self._keys[connection.id], 1, timestamp, timestamp)
        self._mark_dirty()
        if self.max_cache_duration == 0:
            self.flush()

    def _should_split(self, timestamp: int) -> bool:
        if not (self._flushed.count or self._pending.count):
            return False  # never an empty split
        started = min(self._flushed.start, self._pending.start)
        return bool(
            (self.max_bag_duration_ns and timestamp - started >= self.max_bag_duration_ns)
            or (self.max_bag_size and self._storage.size() >= self.max_bag_size))

    def _mark_dirty(self):
        if self._dirty_since is None:
            self._dirty_since = self._clock()

    def metadata(self) -> dict:
        """The bag's metadata as it is on disk (what the last flush wrote)."""
        span = _Span()
        span.merge(self._done)
        span.merge(self._flushed)
        files = self._done_files + [self._flushed.file_entry(self._file_name)]
        return _bag_metadata(self.storage_id, files, span, self._topics)

    def flush(self):
        """Put everything received on disk, then the metadata that covers it."""
        self._storage.flush()
        self._flushed.merge(self._pending)
        self._pending = _Span()
        self._dirty_since = None
        _write_metadata(self.path, self.metadata())

    def flush_if_due(self) -> bool:
        """Flush if something has waited ``max_cache_duration``; return whether it did."""
        if (self._dirty_since is not None
                and self._clock() - self._dirty_since >= self.max_cache_duration):
            self.flush()
            return True
        return False

    def split(self):
        """Close the current storage file and continue in a new one."""
        self.flush()
        self._storage.close(_metadata_text(self.metadata(), key=None))
        self._done_files.append(self._flushed.file_entry(self._file_name))
        self._done.merge(self._flushed)
        self._open_file()
        self.flush()

    def close(self):
        """Flush and close the bag (safe to call twice)."""
        if self._storage is None:
            return
        try:
            self.flush()
            self._storage.close(_metadata_text(self.metadata(), key=None))
        finally:
            self._storage = None
            self._lock.release()

    def __enter__(self):
        """Use as ``with BagWriter(...) as writer:``; closed on exit."""
        return self

    def __exit__(self, *exc_info):
        """Close, whatever happened in the block."""
        self.close()
        return False


def open_writer(path: str, storage_id: str = DEFAULT_STORAGE_ID, **options) -> BagWriter:
    """Create a bag for writing at ``path`` (see :class:`BagWriter` for ``options``).

    :raises ValueError: for an unknown storage id or an existing output folder.
    """
    return BagWriter(path, storage_id, **options)


def add_topic(writer: BagWriter, topic: str, type_name: str, offered_qos) -> Connection:
    """Add a topic to ``writer`` with its definition and the offered QoS profiles.

    :raises LookupError: when the type's definition is not installed.
    """
    return writer.add_topic(topic, type_name, offered_qos)


# ---------------------------------------------------------------- repair and reindex


class _Unreadable(Exception):
    """A storage file with nothing that can be recovered."""


def _read_bytes_at(data: bytes, offset: int) -> tuple[bytes, int]:
    (size,) = struct.unpack_from('<I', data, offset)
    end = offset + 4 + size
    if end > len(data):
        raise ValueError('field runs past its record')
    return data[offset + 4:end], end


def _read_string_at(data: bytes, offset: int) -> tuple[str, int]:
    raw, offset = _read_bytes_at(data, offset)
    return raw.decode(), offset


class _McapScan:
    """What a damaged MCAP file still holds, read front to back until the first damage."""

    def __init__(self):
        self.schemas: dict[int, tuple[str, str, bytes]] = {}
        self.channels: dict[int, tuple[int, str, str, dict]] = {}
        self.groups: list[list[tuple]] = []  # messages (channel, log time, publish time, data)
        self.good_end = 0  # end of the last record that was read whole
        self.damage = ''
        self.partial = 0  # messages recovered from a chunk cut off by the damage

    def message_count(self) -> int:
        return sum(len(group) for group in self.groups)

    def records(self, data: bytes, *, partial: bool):
        """Yield ``(opcode, body)`` of the records in ``data``; at a cut, stop if ``partial``."""
        offset = 0
        while offset < len(data):
            if offset + _RECORD_HEAD > len(data):
                if partial:
                    return
                raise ValueError('record cut off inside its chunk')
            (size,) = struct.unpack_from('<Q', data, offset + 1)
            end = offset + _RECORD_HEAD + size
            if end > len(data):
                if partial:
                    return
                raise ValueError('record runs past its chunk')
            yield data[offset], data[offset + _RECORD_HEAD:end]
            offset = end

    def take(self, opcode: int, body: bytes, messages: list):
        """Keep a schema, channel or message record (messages into ``messages``)."""
        if opcode == _OP_SCHEMA:
            (schema_id,) = struct.unpack_from('<H', body, 0)
            name, offset = _read_string_at(body, 2)
            encoding, offset = _read_string_at(body, offset)
            data, _ = _read_bytes_at(body, offset)
            self.schemas[schema_id] = (name, encoding, data)
        elif opcode == _OP_CHANNEL:
            channel_id, schema_id = struct.unpack_from('<HH', body, 0)
            topic, offset = _read_string_at(body, 4)
            encoding, offset = _read_string_at(body, offset)
            pairs, _ = _read_bytes_at(body, offset)
            metadata, offset = {}, 0
            while offset < len(pairs):
                key, offset = _read_string_at(pairs, offset)
                metadata[key], offset = _read_string_at(pairs, offset)
            self.channels[channel_id] = (schema_id, topic, encoding, metadata)
        elif opcode == _OP_MESSAGE:
            channel_id, _sequence, log_time, publish_time = struct.unpack_from('<HIQQ', body, 0)
            if channel_id in self.channels:  # a message before its channel is not readable
                messages.append((channel_id, log_time, publish_time, body[22:]))

    def chunk(self, body: bytes, *, partial: bool) -> list:
        """The messages of a chunk record (of its whole records only, if ``partial``)."""
        _start, _end, size, crc = struct.unpack_from('<QQQI', body, 0)
        compression, offset = _read_string_at(body, 28)
        (length,) = struct.unpack_from('<Q', body, offset)
        records = body[offset + 8:offset + 8 + length]
        if partial:
            if compression:
                return []  # a cut compressed chunk cannot be decoded
        elif len(records) != length:
            raise ValueError('chunk shorter than its length')
        elif compression:
            records = mcap_decompress(records, compression, size, crc)
        elif len(records) != size or (crc and zlib.crc32(records) != crc):
            raise ValueError('chunk checksum mismatch')
        messages = []
        for opcode, inner in self.records(records, partial=partial):
            self.take(opcode, inner, messages)
        return messages


def _scan_mcap(data: bytes) -> _McapScan:
    """Read an MCAP file's data section up to its first damage (or its data-end record)."""
    scan = _McapScan()
    if not data.startswith(_MCAP_MAGIC):
        raise _Unreadable('empty file' if not data else 'not an MCAP file')
    offset = scan.good_end = len(_MCAP_MAGIC)
    loose: list | None = None  # messages outside chunks, grouped while they follow each other
    while True:
        if offset == len(data):
            scan.damage = f'the file ends at offset {offset} without a footer'
            return scan
        if offset + _RECORD_HEAD > len(data):
            scan.damage = f'a record header is cut off at offset {offset}'
            return scan
        opcode = data[offset]
        (size,) = struct.unpack_from('<Q', data, offset + 1)
        end = offset + _RECORD_HEAD + size
        body = data[offset + _RECORD_HEAD:end]
        if end > len(data):
            scan.damage = f'a record (opcode {opcode:#04x}) is cut off at offset {offset}'
            if opcode == _OP_CHUNK:
                try:
                    recovered = scan.chunk(body, partial=True)
                except (struct.error, ValueError, UnicodeDecodeError):
                    recovered = []
                if recovered:
                    scan.groups.append(recovered)
                    scan.partial = len(recovered)
            return scan
        if opcode in (_OP_DATA_END, _OP_FOOTER):
            scan.damage = f'the index (summary) after offset {offset} is damaged'
            return scan  # the data section is whole
        try:
            if opcode == _OP_CHUNK:
                scan.groups.append(scan.chunk(body, partial=False))
                loose = None
            elif opcode == _OP_MESSAGE:
                if loose is None:
                    loose = []
                    scan.groups.append(loose)
                scan.take(opcode, body, loose)
            elif opcode != _OP_HEADER or offset != len(_MCAP_MAGIC):
                scan.take(opcode, body, [])
        except (struct.error, ValueError, UnicodeDecodeError, ReaderError) as error:
            scan.damage = f'a damaged record (opcode {opcode:#04x}) at offset {offset}: {error}'
            return scan
        offset = scan.good_end = end


def _read_storage(path: str, storage_id: str):
    """``(connections, metadata)`` of one storage file, from rosbags' reader of that storage."""
    reader = (McapReader if storage_id == 'mcap' else Sqlite3Reader)(Path(path))
    reader.open()
    try:
        return list(reader.connections), reader.metadata
    finally:
        reader.close()


def _mcap_is_whole(path: str, verify: bool) -> bool:
    """Whether rosbags reads the file: its index, and with ``verify`` every chunk as well."""
    try:
        reader = McapReader(Path(path))
        reader.open()
        try:
            if verify:  # decodes every chunk, checking its size and checksum
                for _ in reader.messages(reader.connections):
                    pass
        finally:
            reader.close()
    except Exception:  # noqa: B902 - a damaged file can fail anywhere in the reader's parsing
        return False
    return True


def _repair_mcap(path: str, verify: bool = True) -> str | None:
    """Make the MCAP file at ``path`` readable again; return what was done (None: it was).

    Everything before the damage is kept: every whole chunk, and the whole messages of a chunk
    that the damage cut off. The file is rewritten next to it and then put in its place.
    Without ``verify`` only the file's index is checked (enough for a file that a killed
    writer cut off), not every chunk's checksum (which means reading the whole file).

    :raises _Unreadable: when not even the file's header is there.
    """
    if _mcap_is_whole(path, verify):
        return None
    with open(path, 'rb') as damaged:
        data = damaged.read()
    scan = _scan_mcap(data)
    temporary = path + '.reindex-tmp'
    if os.path.exists(temporary):
        os.remove(temporary)  # left by a repair that was itself interrupted
    out = _McapFile(temporary)
    try:
        schema_ids = {old: out.add_schema(*schema) for old, schema in scan.schemas.items()}
        for channel_id, (schema_id, topic, encoding, metadata) in scan.channels.items():
            out.add_channel(channel_id, schema_ids.get(schema_id, 0), topic, encoding, metadata)
        for group in scan.groups:
            for channel_id, log_time, publish_time, payload in group:
                out.write(channel_id, log_time, payload, publish_time)
            out.flush(summary=False)  # one chunk per chunk that was there
        out.close()
    except BaseException:
        os.remove(temporary)
        raise
    os.replace(temporary, path)
    name = os.path.basename(path)
    partial = (f', {scan.partial} of them from a chunk cut off by the damage'
               if scan.partial else '')
    lost = len(data) - scan.good_end
    return (f"Repaired '{name}': {scan.message_count()} messages recovered{partial}; the "
            f'{lost} bytes from offset {scan.good_end} on were not usable ({scan.damage})')


def _recover_sqlite3(path: str) -> str | None:
    """Let SQLite roll back the transaction a killed writer left; return a note if it did.

    rosbags reads sqlite3 files immutable (ignoring a journal), so the rollback must happen
    before it reads; opening the file for writing and reading it makes SQLite do that.
    """
    journal = os.path.exists(path + '-journal')
    try:
        connection = sqlite3.connect(path)
        try:
            connection.execute('SELECT count(*) FROM messages').fetchone()
        finally:
            connection.close()
    except sqlite3.DatabaseError as error:
        raise _Unreadable(str(error)) from None
    if journal and not os.path.exists(path + '-journal'):
        return (f"Rolled back the unfinished transaction in '{os.path.basename(path)}' "
                '(what was not committed is lost)')
    return None


def _file_topics(connections) -> list[tuple[dict, int]]:
    """``(topic metadata, message count)`` per connection of one storage file."""
    entries = []
    for connection in connections:
        type_hash = connection.digest
        if not type_hash and connection.msgdef.format != MessageDefinitionFormat.NONE:
            # MCAP files keep the hash in channel metadata, which rosbags' reader does not
            # return; it follows from the stored definition.
            encoding = ('ros2idl' if connection.msgdef.format == MessageDefinitionFormat.IDL
                        else 'ros2msg')
            try:
                type_hash = _definition_hash(encoding, connection.msgdef.data,
                                             connection.msgtype)
            except Exception:  # noqa: B902 - an unparsable definition just has no hash
                type_hash = ''
        metadata = _topic_metadata(connection.topic, connection.msgtype,
                                   connection.ext.serialization_format,
                                   connection.ext.offered_qos_profiles, type_hash)
        entries.append((metadata, connection.msgcount))
    return entries


def _reindex_locked(path: str, storage_id: str | None, allow_empty: bool = False,
                    verify: bool = True):
    storage_id, names = _storage_files(path, storage_id)
    if not names:
        raise ValueError(f"No storage files found in bag '{path}'")
    notes, files, span, topics = [], [], _Span(), {}
    for name in names:
        file_path = os.path.join(path, name)
        try:
            note = (_repair_mcap(file_path, verify) if storage_id == 'mcap'
                    else _recover_sqlite3(file_path))
            connections, storage_metadata = _read_storage(file_path, storage_id)
        except (_Unreadable, ReaderError, sqlite3.DatabaseError) as error:
            notes.append(f"Skipped '{name}': {error}")
            continue
        if note:
            notes.append(note)
        file_span = _Span()
        for metadata, count in _file_topics(connections):
            key = _topic_key(metadata)
            topics.setdefault(key, metadata)
            file_span.add(key, count, storage_metadata.start_time,
                          storage_metadata.end_time - 1)
        files.append(file_span.file_entry(name))
        span.merge(file_span)
    if not files and not allow_empty:
        raise ValueError(f"No readable storage file in bag '{path}': {'; '.join(notes)}")
    information = _bag_metadata(storage_id, files, span, topics)
    if files:
        _write_metadata(path, information)
    return information, notes


def reindex(path: str, storage_id: str | None = None) -> tuple[dict, list[str]]:
    """Rebuild ``metadata.yaml`` of the bag at ``path`` from its storage files, as rosbag2's
    ``ros2 bag reindex`` does; first make every storage file readable again.

    A damaged MCAP file (a recorder killed while writing) is repaired: what is before the
    damage is kept (:func:`_repair_mcap`). An sqlite3 file's unfinished transaction is rolled
    back. A file with nothing to recover (no MCAP header, not a database) is left as it is and
    out of the metadata. Returns the new metadata and one note per file repaired or skipped.

    :raises ValueError: when ``path`` is no directory, has no readable storage file, or is
        being recorded to.
    """
    if not os.path.isdir(path):
        raise ValueError(f"Bag '{path}' does not exist or is not a directory")
    lock = _BagLock(path)
    try:
        return _reindex_locked(path, storage_id)
    finally:
        lock.release()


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
        raise ValueError(f"Bag '{path}' has no metadata.yaml (`ros2 bag reindex {path}` "
                         'rebuilds it)')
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
