"""The bag directory: its storage files, their split numbering and the writer's lock."""
import fcntl
import os
import re

from .common import STORAGE_IDS, _EXTENSIONS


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
