"""Child processes (nodes, ``ros2`` verbs) that are always stopped, and stopped cleanly.

A ROS node is stopped with SIGTERM (rclpy turns it into ``ExternalShutdownException`` and the node
cleans up: a recorder finalises its bag). SIGINT is not used because a child started from a
non-interactive shell ignores it until ``rclpy.init()``. SIGKILL is the last resort after a
deadline, because a killed node stays in the DDS graph for the lease duration (~20 s).
"""
import os
import re
import signal
import subprocess
import time

from .graph import wait_for


class ManagedProcess:
    """One named child process, optionally logging stdout and stderr to ``log_path``.

    Usable as a context manager: ``with ManagedProcess(...) as proc:`` starts it and stops it on
    exit, whatever happens in the block.
    """

    def __init__(self, name: str, cmd: list[str], env: dict, log_path: str | None = None):
        """Describe the process; nothing runs until :meth:`start`."""
        self.name = name
        self.cmd = list(cmd)
        self.env = dict(env)
        self.log_path = None if log_path is None else os.fspath(log_path)
        self._popen: subprocess.Popen | None = None
        self._log = None

    def __repr__(self):
        """Show name, PID and state, for test failure messages."""
        return f'ManagedProcess({self.name!r}, pid={self.pid}, returncode={self.poll()})'

    @property
    def pid(self) -> int | None:
        """PID of the running (or finished) process, None before :meth:`start`."""
        return None if self._popen is None else self._popen.pid

    def start(self) -> 'ManagedProcess':
        """Start the process (stdout and stderr both go to ``log_path`` when given)."""
        if self._popen is not None:
            raise RuntimeError(f'{self.name} was already started')
        if self.log_path is not None:
            self._log = open(self.log_path, 'wb')
        self._popen = subprocess.Popen(
            self.cmd, env=self.env, stdin=subprocess.DEVNULL,
            stdout=self._log, stderr=subprocess.STDOUT if self._log else None)
        return self

    def poll(self) -> int | None:
        """Return the exit code, or None while running (or before start)."""
        return None if self._popen is None else self._popen.poll()

    def output(self) -> str:
        """Return what the process has written to its log so far ('' without a log)."""
        if self.log_path is None or not os.path.exists(self.log_path):
            return ''
        with open(self.log_path, 'rb') as log:
            return log.read().decode(errors='replace')

    def wait_for_output(self, pattern: str, timeout_s: float) -> re.Match | None:
        """Wait until the log matches the regular expression ``pattern``; None on timeout.

        Returns early (None) when the process exits without having printed it.
        """
        regex = re.compile(pattern, re.MULTILINE)

        def matched_or_exited():
            exited = self.poll() is not None
            return regex.search(self.output()) or exited

        result = wait_for(matched_or_exited, timeout_s, poll_s=0.02)
        return result if isinstance(result, re.Match) else regex.search(self.output())

    def wait(self, timeout_s: float) -> int | None:
        """Wait for the process to exit by itself; return its exit code, None on timeout."""
        try:
            return self._popen.wait(timeout=max(0.0, timeout_s))
        except subprocess.TimeoutExpired:
            return None

    def _terminate(self):
        # By PID: the process itself, never a group or a name, so nothing else is hit.
        if self.poll() is None:
            try:
                os.kill(self._popen.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass

    def _reap(self, deadline: float) -> int:
        code = self.wait(deadline - time.monotonic())
        if code is None:
            self._popen.kill()
            code = self._popen.wait()
        if self._log is not None:
            self._log.close()
            self._log = None
        return code

    def stop(self, timeout_s: float = 5.0) -> int:
        """Stop with SIGTERM, SIGKILL after ``timeout_s``; return the exit code.

        Safe to call more than once and on a process that has already exited.
        """
        if self._popen is None:
            raise RuntimeError(f'{self.name} was never started')
        self._terminate()
        return self._reap(time.monotonic() + timeout_s)

    def __enter__(self):
        """Start (unless already started) and return self."""
        if self._popen is None:
            self.start()
        return self

    def __exit__(self, *exc_info):
        """Stop, whatever happened in the block."""
        self.stop()
        return False


def stop_all(processes, timeout_s: float = 5.0) -> list[int | None]:
    """Stop several processes: SIGTERM to all first, then reap each against one deadline.

    Signalling all before waiting lets them shut down in parallel. Processes that were never
    started are skipped (None in the returned list of exit codes, which follows input order).
    """
    started = [p for p in processes if p.pid is not None]
    for process in reversed(started):
        process._terminate()
    deadline = time.monotonic() + timeout_s
    codes = {id(p): p._reap(deadline) for p in started}
    return [codes.get(id(p)) for p in processes]
