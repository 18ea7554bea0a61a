"""Child processes (nodes, ``ros2`` verbs) that are always stopped, and stopped cleanly.

A ROS node is stopped with SIGTERM (rclpy turns it into ``ExternalShutdownException`` and the node
cleans up: a recorder finalises its bag). SIGINT is not used because a child started from a
non-interactive shell ignores it until ``rclpy.init()``. SIGKILL is the last resort after a
deadline, because a killed node stays in the DDS graph for the lease duration (~20 s).

:class:`ProcessGroup` watches several of them and respawns those that exit unexpectedly, by the
rules of :class:`~.respawn.RespawnPolicy` (ROS 2 launch's ``respawn`` / ``respawn_delay``,
systemd's ``Restart=`` / ``RestartSec=``), and keeps a status file of PIDs, start times and
restart counts. A tool that signals a child of a run it did not start (a test, the fault
matrix) opens it with tank_launch.children.open_child: a pidfd checked against the start
time, never a remembered PID, since PIDs wrap (at 32768 on small machines) and a dead node's
may be reused.
"""
from dataclasses import asdict, dataclass
import json
import os
import re
import signal
import subprocess
import time

from ros2_lite.api.graph import wait_for

from tank_launch.children import process_start_ticks
from tank_launch.respawn import RespawnPolicy


class ManagedProcess:
    """One named child process, optionally logging stdout and stderr to ``log_path``.

    Usable as a context manager: ``with ManagedProcess(...) as proc:`` starts it and stops it on
    exit, whatever happens in the block. :meth:`restart` runs the same command again; the log
    is appended to, so it keeps the history of every run.
    """

    def __init__(self, name: str, cmd: list[str], env: dict, log_path: str | None = None):
        """Describe the process; nothing runs until :meth:`start`."""
        self.name = name
        self.cmd = list(cmd)
        self.env = dict(env)
        self.log_path = None if log_path is None else os.fspath(log_path)
        self._popen: subprocess.Popen | None = None
        #: The running process's start time (process_start_ticks), with its PID what names it.
        self.start_ticks: int | None = None
        self._log = None
        #: How many times :meth:`restart` started the command again.
        self.restarts = 0
        # Where the current run's output starts in the log, so that waiting for a line after a
        # restart does not match what the previous run printed.
        self._run_offset = 0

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
        self._spawn('wb', marker=None)
        return self

    def restart(self, timeout_s: float = 5.0) -> 'ManagedProcess':
        """Stop the process if it still runs (as :meth:`stop`), then start the command again.

        Same command and environment, a new PID. The log is appended to, after a marker line
        that says which restart this is and how the previous run ended.
        """
        if self._popen is None:
            raise RuntimeError(f'{self.name} was never started')
        previous_pid = self._popen.pid
        code = self.stop(timeout_s)
        number = self.restarts + 1
        self._spawn('ab', marker=f'--- {self.name}: restart {number}, pid {previous_pid}'
                                 f' ended with exit code {code}; new process follows ---\n')
        self.restarts = number  # counted once it runs: a failed Popen raised above
        return self

    def _spawn(self, log_mode: str, marker: str | None):
        log = None
        if self.log_path is not None:
            log = open(self.log_path, log_mode)
            if marker is not None:
                log.write(marker.encode())
                log.flush()
            self._run_offset = log.tell()
        try:
            popen = subprocess.Popen(
                self.cmd, env=self.env, stdin=subprocess.DEVNULL,
                stdout=log, stderr=subprocess.STDOUT if log else None)
        except BaseException:
            if log is not None:
                log.close()
            raise
        self._popen, self._log = popen, log
        # Not reaped yet, so the PID is still this child's.
        self.start_ticks = process_start_ticks(popen.pid)

    def poll(self) -> int | None:
        """Return the exit code, or None while running (or before start)."""
        return None if self._popen is None else self._popen.poll()

    def output(self, current_run: bool = False) -> str:
        """Return what the process has written to its log so far ('' without a log).

        The whole log, every run, unless ``current_run``: then only since the last (re)start.
        """
        if self.log_path is None or not os.path.exists(self.log_path):
            return ''
        with open(self.log_path, 'rb') as log:
            if current_run:
                log.seek(self._run_offset)
            return log.read().decode(errors='replace')

    def wait_for_output(self, pattern: str, timeout_s: float) -> re.Match | None:
        """Wait until the log matches the regular expression ``pattern``; None on timeout.

        Only the current run's output counts (all of it for a process never restarted).
        Returns early (None) when the process exits without having printed it.
        """
        regex = re.compile(pattern, re.MULTILINE)

        def matched_or_exited():
            exited = self.poll() is not None
            return regex.search(self.output(current_run=True)) or exited

        result = wait_for(matched_or_exited, timeout_s, poll_s=0.02)
        if isinstance(result, re.Match):
            return result
        return regex.search(self.output(current_run=True))

    def wait(self, timeout_s: float) -> int | None:
        """Wait for the process to exit by itself; return its exit code, None on timeout."""
        try:
            return self._popen.wait(timeout=max(0.0, timeout_s))
        except subprocess.TimeoutExpired:
            return None

    def send_signal(self, sig: int) -> None:
        """Send ``sig`` to the process, if it still runs (by its Popen: a child not yet
        reaped keeps its PID, so no other process can be hit)."""
        if self.poll() is None:
            self._popen.send_signal(sig)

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


# Event kinds of ProcessGroup.
LOST = 'lost'            # exited unexpectedly; a restart is scheduled after ``delay_s``
RESTARTED = 'restarted'  # started again: ``new_pid``, at ``restart_wall_s``
DEAD = 'dead'            # exited and stays dead: ``reason`` says why (the owner decides)

# Member states of ProcessGroup (and DEAD: exited, not to be restarted).
IDLE, RUNNING, RESTARTING, STOPPED = 'idle', 'running', 'restarting', 'stopped'


@dataclass(frozen=True)
class ProcessEvent:
    """One exit or restart of a child of a :class:`ProcessGroup`.

    ``pid`` and ``exit_code`` are those of the process that exited (negative code: killed by
    that signal; for a restart, the process it replaces). ``lost_wall_s`` is the wall time
    (``time.time()``, seconds) when :meth:`ProcessGroup.poll` noticed the exit, so it lags the
    exit by up to one poll period. ``restarts`` counts the name's restarts so far (for
    RESTARTED, this one included). ``restart_wall_s`` / ``new_pid``: RESTARTED only.
    ``delay_s``: the wait before the restart (LOST, RESTARTED). ``reason``: why, in words
    (``'gave up after 5 restarts (max_restarts=5)'``, ``'clean exit (code 0)'``,
    ``'respawn off'``, ``'restart failed: ...'``, ``'exited before the stop'``).
    """

    kind: str
    name: str
    pid: int
    exit_code: int
    lost_wall_s: float
    restarts: int
    restart_wall_s: float | None = None
    new_pid: int | None = None
    delay_s: float | None = None
    reason: str = ''

    def as_dict(self) -> dict:
        """The fields as a JSON-ready dict."""
        return asdict(self)

    def __str__(self):
        """One line for a console or log."""
        head = f'{self.name} (pid {self.pid}) exited with code {self.exit_code}'
        if self.kind == LOST:
            return f'{head}: restart {self.restarts + 1} in {self.delay_s:g} s'
        if self.kind == RESTARTED:
            return (f'{self.name} restarted as pid {self.new_pid} (restart {self.restarts}, '
                    f'{self.restart_wall_s - self.lost_wall_s:.2f} s after the loss)')
        return f'{head}: left dead, {self.reason}'


class _Member:
    """A ProcessGroup's bookkeeping for one child."""

    def __init__(self, process: ManagedProcess, policy: RespawnPolicy):
        self.process = process
        self.policy = policy
        self.state = IDLE
        self.restarts = 0         # every restart, reported in the status file
        self.attempts = 0         # restarts in the current run of failures (the policy's input)
        self.started_s = 0.0      # time.monotonic() of the last (re)start
        self.due_s = 0.0          # time.monotonic() when a scheduled restart is due
        self.lost: ProcessEvent | None = None   # the LOST event a scheduled restart answers


class ProcessGroup:
    """Several named :class:`ManagedProcess` children, respawned by a policy each.

    Not a thread: the owner calls :meth:`poll` from its own loop (it never blocks), which
    notices exits, schedules restarts after the policy's delay and performs them when due, so
    a restart happens within one poll period of its due time. Every exit and restart becomes a
    :class:`ProcessEvent` (:meth:`poll` returns the new ones, :attr:`events` keeps them all).

    ``status_path`` (optional) is rewritten atomically whenever a PID or a restart count
    changes, as ``{"<name>": {"pid": <int>, "restarts": <int>}}`` for every child started at
    least once (a dead child keeps its last PID).

    Exits during :meth:`stop` / :meth:`stop_all` are the owner's orderly stop: not faults, not
    respawned. Stopping is :func:`stop_all`'s: SIGTERM by PID, SIGKILL after the deadline.
    Usable as a context manager that stops every child on exit.
    """

    def __init__(self, status_path=None, policy: RespawnPolicy | None = None,
                 stop_timeout_s: float = 5.0):
        """``policy``: the default for :meth:`add` (``RespawnPolicy()`` when None);
        ``stop_timeout_s``: the SIGKILL deadline of stops and of restarts of a live child.
        """
        if policy is not None and not isinstance(policy, RespawnPolicy):
            raise ValueError(f'policy must be a RespawnPolicy, got {policy!r}')
        if (isinstance(stop_timeout_s, bool) or not isinstance(stop_timeout_s, (int, float))
                or not stop_timeout_s >= 0):
            raise ValueError(f'stop_timeout_s must be a number of seconds >= 0, '
                             f'got {stop_timeout_s!r}')
        self.status_path = None if status_path is None else os.fspath(status_path)
        self.policy = RespawnPolicy() if policy is None else policy
        self.stop_timeout_s = stop_timeout_s
        self._members: dict[str, _Member] = {}
        self._events: list[ProcessEvent] = []
        self._returned = 0        # events already handed out by poll()
        self._written = None      # the status last written, to write only on a change

    def add(self, process: ManagedProcess, policy: RespawnPolicy | None = None,
            start: bool = False) -> ManagedProcess:
        """Add a child under its ``name`` (unique) with ``policy`` (default: the group's).

        Started now when ``start``, otherwise by :meth:`start`. Returns the process.
        """
        if process.name in self._members:
            raise ValueError(f'a process named {process.name!r} is already in the group')
        if policy is not None and not isinstance(policy, RespawnPolicy):
            raise ValueError(f'policy must be a RespawnPolicy, got {policy!r}')
        if process.pid is not None:
            raise ValueError(f'{process.name} was already started; add it before starting')
        self._members[process.name] = _Member(process, policy or self.policy)
        if start:
            self.start(process.name)
        return process

    def start(self, *names: str) -> None:
        """Start the named children, or with no names every child not started yet."""
        members = [self._member(n) for n in names] if names else [
            m for m in self._members.values() if m.state == IDLE]
        for member in members:
            if member.state != IDLE:
                raise RuntimeError(f'{member.process.name} was already started')
        try:
            for member in members:
                member.process.start()
                member.state, member.started_s = RUNNING, time.monotonic()
        finally:
            self._write_status_if_changed()

    def poll(self) -> list[ProcessEvent]:
        """Notice exits, schedule and perform due restarts; return the events since last time.

        Never blocks (a due restart of an exited child only starts a new process).
        """
        for member in self._members.values():
            if member.state == RUNNING:
                code = member.process.poll()
                if code is not None:
                    self._on_exit(member, code)
            if member.state == RESTARTING and time.monotonic() >= member.due_s:
                self._respawn(member)
        self._write_status_if_changed()
        new = self._events[self._returned:]
        self._returned = len(self._events)
        return new

    def _on_exit(self, member: _Member, code: int):
        now_s = time.monotonic()
        decision = member.policy.decide(code, member.attempts, uptime_s=now_s - member.started_s)
        kind = LOST if decision.restart else DEAD
        event = ProcessEvent(kind, member.process.name, member.process.pid, code, time.time(),
                             member.restarts, delay_s=decision.delay_s, reason=decision.reason)
        self._events.append(event)
        if decision.restart:
            member.state, member.due_s, member.lost = RESTARTING, now_s + decision.delay_s, event
            member.attempts = decision.attempt
        else:
            member.state = DEAD
            member.process.stop(0.0)  # already exited: only reaps it and closes its log

    def _respawn(self, member: _Member):
        lost = member.lost
        try:
            member.process.restart(self.stop_timeout_s)
        except OSError as exc:  # the executable vanished, fds or memory exhausted, ...
            member.state = DEAD
            self._events.append(ProcessEvent(
                DEAD, lost.name, lost.pid, lost.exit_code, lost.lost_wall_s, member.restarts,
                reason=f'restart failed: {exc}'))
            return
        member.restarts += 1
        member.state, member.started_s, member.lost = RUNNING, time.monotonic(), None
        self._events.append(ProcessEvent(
            RESTARTED, lost.name, lost.pid, lost.exit_code, lost.lost_wall_s, member.restarts,
            restart_wall_s=time.time(), new_pid=member.process.pid, delay_s=lost.delay_s,
            reason=lost.reason))

    def _begin_stop(self, member: _Member):
        # A child that exited before the owner asked for the stop was lost, not stopped: record
        # that (poll() had not seen it yet), but a stop is no time to respawn it.
        if member.state == RUNNING and member.process.poll() is not None:
            self._events.append(ProcessEvent(
                DEAD, member.process.name, member.process.pid, member.process.poll(),
                time.time(), member.restarts, reason='exited before the stop'))
        member.state, member.lost = STOPPED, None

    def stop(self, name: str, timeout_s: float | None = None) -> int | None:
        """Stop one child for good (no respawn); its exit code, None if it never started."""
        member = self._member(name)
        self._begin_stop(member)
        if member.process.pid is None:
            return None
        return member.process.stop(self.stop_timeout_s if timeout_s is None else timeout_s)

    def stop_all(self, timeout_s: float | None = None) -> dict[str, int | None]:
        """Stop every child (as :func:`stop_all`); exit codes by name, None if never started."""
        for member in self._members.values():
            self._begin_stop(member)
        processes = [m.process for m in self._members.values()]
        codes = stop_all(processes, self.stop_timeout_s if timeout_s is None else timeout_s)
        return {p.name: code for p, code in zip(processes, codes)}

    @property
    def events(self) -> list[ProcessEvent]:
        """Every event so far, oldest first (a copy)."""
        return list(self._events)

    def state(self, name: str) -> str:
        """``'idle'``, ``'running'``, ``'restarting'``, ``'dead'`` or ``'stopped'``."""
        return self._member(name).state

    def restarts(self, name: str) -> int:
        """How many times the group restarted ``name``."""
        return self._member(name).restarts

    def dead(self) -> list[str]:
        """Names of children that exited and will not be restarted (not those stopped)."""
        return [n for n, m in self._members.items() if m.state == DEAD]

    def status(self) -> dict:
        """``{name: {"pid": int, "start_ticks": int, "restarts": int}}`` of every child
        started at least once (``start_ticks``: process_start_ticks, for open_child)."""
        return {name: {'pid': m.process.pid, 'start_ticks': m.process.start_ticks,
                       'restarts': m.restarts}
                for name, m in self._members.items() if m.process.pid is not None}

    def _write_status_if_changed(self):
        status = self.status()
        if self.status_path is None or status == self._written:
            return
        # Write a temporary file next to it and rename: a reader sees the old or the new
        # content, never a half-written file. No fsync: the file is for live readers, and a
        # machine crash ends the run it describes anyway.
        tmp_path = f'{self.status_path}.{os.getpid()}.tmp'
        try:
            with open(tmp_path, 'w') as tmp:
                json.dump(status, tmp, indent=2)
                tmp.write('\n')
            os.replace(tmp_path, self.status_path)
        except BaseException:
            if os.path.exists(tmp_path):
                os.unlink(tmp_path)
            raise
        self._written = status

    def _member(self, name: str) -> _Member:
        try:
            return self._members[name]
        except KeyError:
            raise KeyError(f'no process named {name!r} in the group') from None

    def __getitem__(self, name: str) -> ManagedProcess:
        """The child named ``name``."""
        return self._member(name).process

    def __contains__(self, name) -> bool:
        """Whether a child is named ``name``."""
        return name in self._members

    def __iter__(self):
        """The children, in the order they were added."""
        return iter([m.process for m in self._members.values()])

    def __len__(self):
        """The number of children."""
        return len(self._members)

    def __enter__(self):
        """Return self (children start with :meth:`start`)."""
        return self

    def __exit__(self, *exc_info):
        """Stop every child, whatever happened in the block."""
        self.stop_all()
        return False
