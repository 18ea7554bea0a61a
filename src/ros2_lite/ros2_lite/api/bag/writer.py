"""The bag directory and its writer (:class:`BagWriter`), which survives its process."""
import os
import time

from rosbags.interfaces import Connection
from rosbags.interfaces import ConnectionExtRosbag2
from rosbags.interfaces import MessageDefinition
from rosbags.interfaces import MessageDefinitionFormat

from .. import interfaces
from .common import (
    DEFAULT_MAX_CACHE_DURATION_S, DEFAULT_STORAGE_ID, STORAGE_IDS, _EXTENSIONS, _definition_hash)
from .metadata import (
    _Span, _bag_metadata, _metadata_text, _qos_text, _topic_key, _topic_metadata, _write_metadata)
from .qos import qos_to_rosbags
from .directory import _BagLock, _next_split_index, _storage_files
from .mcap import _McapFile
from .repair import _reindex_locked
from .sqlite import _Sqlite3File


_STORAGE_FILES = {'mcap': _McapFile, 'sqlite3': _Sqlite3File}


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
