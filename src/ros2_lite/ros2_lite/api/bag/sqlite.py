"""The sqlite3 storage file (rosbags' writer, committed at every flush)."""
import os
from pathlib import Path
import sqlite3

from rosbags.interfaces import Connection
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer
from .common import BAG_FORMAT_VERSION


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
