"""The MCAP storage file a writer keeps complete after every flush (mcap.dev/spec)."""
import os
import struct
import zlib

from rosbags.interfaces import Connection
from rosbags.interfaces import MessageDefinitionFormat
from .common import _NO_TIME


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
