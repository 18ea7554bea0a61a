"""A node's state on disk, so that a restarted node continues where it stopped (pure).

A DCS controller restarts from its last saved state (a "hot restart"); here a node given a
``state_file`` writes its state after every sample and, when it starts and finds the file,
continues from it. JSON keeps it readable; inf and nan are written as Infinity and NaN
(Python's json reads them back).

The write is atomic: the state is written whole into a scratch file of the writing process
(``.NAME.PID.swap`` beside it), which then takes the state file's name in one step, so a
node killed mid-write leaves the previous state, never half a file. On Linux the step is
renameat2's RENAME_EXCHANGE: the old state becomes the scratch file, which the next save
overwrites in place (so the state is for the node that starts after its writer ended, as a
respawned node does: a reader that held the file open across the writer's next save would see
that save's bytes). A scratch file renamed over the old one instead (os.replace, the
fallback where the exchange is not supported) costs a new inode per save, and on ext4 its
blocks are allocated at once (auto_da_alloc): 300-450 us a save on this project's machines
against 23 us, and a lockstep sample of 3 tanks saves six states (docs/deployment.md).
"""
from __future__ import annotations

import ctypes
import errno
import json
import os
from pathlib import Path
from typing import Optional

_AT_FDCWD = -100
_RENAME_EXCHANGE = 2
_renameat2 = getattr(ctypes.CDLL(None, use_errno=True), 'renameat2', None)
#: False once the exchange was refused (no such call, or a file system without it).
_exchange_works = _renameat2 is not None


def _exchange(a: Path, b: Path) -> bool:
    """Swap the names ``a`` and ``b`` atomically; False if ``a`` is not there.

    OSError if the exchange is not supported (the caller falls back to a rename).
    """
    if _renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b),
                  _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err == errno.ENOENT and not os.path.lexists(a):
        return False
    raise OSError(err, os.strerror(err), str(a))


def save(path, state: dict) -> None:
    """Write ``state`` to ``path`` atomically (see the module docstring)."""
    global _exchange_works
    path = Path(path)
    scratch = path.with_name(f'.{path.name}.{os.getpid()}.swap')
    data = json.dumps(state).encode()
    fd = os.open(scratch, os.O_WRONLY | os.O_CREAT, 0o644)
    try:
        done = 0
        while done < len(data):
            done += os.pwrite(fd, data[done:], done)
        os.ftruncate(fd, len(data))
    finally:
        os.close(fd)
    if _exchange_works:
        try:
            if _exchange(path, scratch):
                return
        except OSError as exc:
            if exc.errno not in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):
                raise
            _exchange_works = False
    os.replace(scratch, path)


def load(path) -> Optional[dict]:
    """The saved state, None if there is none; ValueError if the file is not a state."""
    if not path:
        return None
    path = Path(path)
    if not path.is_file():
        return None
    try:
        state = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f'{path}: not a saved state: {exc}') from None
    if not isinstance(state, dict):
        raise ValueError(f'{path}: not a saved state')
    return state
