"""Repair and reindex: ``metadata.yaml`` rebuilt from the storage files, an MCAP file cut
off in the middle of a write made whole (``ros2 bag reindex``)."""
import os
from pathlib import Path
import sqlite3
import struct
import zlib

from rosbags.interfaces import MessageDefinitionFormat
from rosbags.rosbag2 import ReaderError
from rosbags.rosbag2.storage_mcap import decompress as mcap_decompress
from rosbags.rosbag2.storage_mcap import McapReader
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader
from .common import _definition_hash
from .mcap import (
    _MCAP_MAGIC, _McapFile, _OP_CHANNEL, _OP_CHUNK, _OP_DATA_END, _OP_FOOTER, _OP_HEADER,
    _OP_MESSAGE, _OP_SCHEMA, _RECORD_HEAD)
from .metadata import _Span, _bag_metadata, _topic_key, _topic_metadata, _write_metadata
from .directory import _BagLock, _storage_files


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
