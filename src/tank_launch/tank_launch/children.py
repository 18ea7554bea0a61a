"""A process another one started, held by a pidfd: signalled without a remembered PID.

A ProcessGroup's status file (tank_launch.processes) lists each child's PID and start time;
a tool or test that signals a node of a run it did not start opens it with
:func:`open_child`. PIDs wrap (at 32768 on small machines) and a dead node's may be reused:
the start time names the process with its PID, and once the pidfd is open its signals reach
that process or none.
"""
from __future__ import annotations

import json
import os
import select
import signal
import time


def process_start_ticks(pid: int) -> int | None:
    """When process ``pid`` started [clock ticks since boot] (``/proc/PID/stat`` field 22);
    None if there is no such process. With the PID, it names one process."""
    try:
        with open(f'/proc/{pid}/stat') as stat:
            text = stat.read()
    except OSError:
        return None
    # Field 2 (the command) is in parentheses and may hold spaces: count after the last ')'.
    return int(text.rsplit(')', 1)[1].split()[19])


class ChildHandle:
    """A process that another one started, held by a pidfd (Linux 5.3).

    Opened by PID and start time (a status file's entry): it refuses a PID that names
    another process by now, and once open its signals reach that process or none, whatever
    the PID is reused for. Close it (or use it as a context manager) when done.
    """

    def __init__(self, name: str, pid: int, start_ticks: int):
        self.name = name
        self.pid = pid
        self._fd = os.pidfd_open(pid)   # ProcessLookupError: no process has that PID
        # The start time read after the pidfd is open: if it is the recorded one, the process
        # was alive throughout, so the pidfd is that process.
        if process_start_ticks(pid) != start_ticks:
            os.close(self._fd)
            raise ProcessLookupError(f'{name}: pid {pid} is no longer the process that was '
                                     f'started (start time {start_ticks})')

    def __repr__(self):
        return f'ChildHandle({self.name!r}, pid={self.pid}, alive={self.alive()})'

    def send_signal(self, sig: int) -> bool:
        """Send ``sig``; False if the process has exited already."""
        try:
            signal.pidfd_send_signal(self._fd, sig)
        except ProcessLookupError:
            return False
        return True

    def alive(self) -> bool:
        """Whether the process still runs (one that exited counts as stopped, reaped or
        not: a pidfd reads ready when its process exits)."""
        poller = select.poll()
        poller.register(self._fd, select.POLLIN)
        return not poller.poll(0)

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        self.close()
        return False


def _status_entry(status_path, name: str, timeout_s: float) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with open(status_path) as status:
                return json.load(status)[name]
        except (FileNotFoundError, KeyError, json.JSONDecodeError):
            if time.monotonic() > deadline:
                raise TimeoutError(f'{name} not in {status_path} within {timeout_s:g} s')
            time.sleep(0.05)   # the file is written by another process: poll it


def open_child(status_path, name: str, timeout_s: float) -> ChildHandle:
    """A :class:`ChildHandle` on child ``name`` of a ProcessGroup's status file, once listed.

    For tools and tests that signal a node of a run they did not start themselves.
    :raises TimeoutError: if the file does not list ``name`` within ``timeout_s``.
    :raises ProcessLookupError: if the listed process is gone.
    """
    entry = _status_entry(status_path, name, timeout_s)
    return ChildHandle(name, int(entry['pid']), int(entry['start_ticks']))
