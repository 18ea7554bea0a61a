"""A ROS_DOMAIN_ID per process, so that concurrent test runs on one machine never share one.

Domain ids 1..101 are safe with Fast DDS's default ports. The id is derived from the PID (so
concurrent processes usually start at different ids) and claimed with an exclusive ``flock`` on
a lock file under /tmp. The lock is held for the life of the process and the kernel drops it
when the process dies, even by SIGKILL, so a crashed run never leaks an id.
"""
import fcntl
import os
import tempfile

FIRST_DOMAIN_ID = 1
LAST_DOMAIN_ID = 101
_LOCK_DIR = os.path.join(tempfile.gettempdir(), 'ros2_lite_domains')

# pid -> (domain id, open lock fd). Keyed by PID so that a forked child claims its own id.
_claimed: dict[int, tuple[int, int]] = {}


def _candidates(pid: int):
    count = LAST_DOMAIN_ID - FIRST_DOMAIN_ID + 1
    start = pid % count
    for offset in range(count):
        yield FIRST_DOMAIN_ID + (start + offset) % count


def _try_claim(domain_id: int) -> int | None:
    path = os.path.join(_LOCK_DIR, f'domain_{domain_id}.lock')
    # O_CLOEXEC: children started by this process must not inherit (and so keep) the lock.
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    return fd


def _claim(claimed: dict, start: int) -> int:
    """The id held in ``claimed`` for this process, else the first free one from ``start``."""
    pid = os.getpid()
    if pid in claimed:
        return claimed[pid][0]
    os.makedirs(_LOCK_DIR, mode=0o777, exist_ok=True)
    for domain_id in _candidates(start):
        # An id this process holds already is locked against itself too: never taken twice.
        fd = _try_claim(domain_id)
        if fd is not None:
            claimed[pid] = (domain_id, fd)
            return domain_id
    raise RuntimeError(
        f'All ROS domain ids {FIRST_DOMAIN_ID}..{LAST_DOMAIN_ID} are in use by other processes '
        f'(locks in {_LOCK_DIR})')


def unique_domain_id() -> int:
    """Return this process's ROS_DOMAIN_ID in 1..101, the same on every call.

    :raises RuntimeError: when all ids are held by other live processes.
    """
    return _claim(_claimed, os.getpid())


# pid -> (second domain id, open lock fd), see another_domain_id.
_second: dict[int, tuple[int, int]] = {}


def another_domain_id() -> int:
    """Return a second ROS_DOMAIN_ID held by this process, never :func:`unique_domain_id`'s.

    For a test that puts a participant on a domain other than its own line's, without
    landing on the domain of another concurrent run. Claimed like the first, for the life
    of the process; the same on every call.

    :raises RuntimeError: when all other ids are held by other live processes.
    """
    unique_domain_id()
    return _claim(_second, os.getpid() + 1)
