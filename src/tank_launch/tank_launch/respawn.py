"""When to restart a child that exited, and after how long (pure: no processes, no clock).

The vocabulary follows the two supervisors users know:

- ROS 2 launch (``ExecuteProcess(respawn=True, respawn_delay=..., respawn_max_retries=...)``):
  a fixed delay before each respawn and a limit on respawns over the action's lifetime, no
  limit by default; an exit while launch is shutting down is never respawned.
- systemd (``Restart=no|on-failure|always``, ``RestartSec=``, ``RestartMaxDelaySec=``,
  ``SuccessExitStatus=``): whether a clean exit is restarted too, and a delay that grows
  towards a cap.

:class:`RespawnPolicy` adds an exponential backoff (``respawn_delay_s * backoff_factor **
(n - 1)`` before restart ``n``, at most ``max_delay_s``), so a node that crashes at once on
every start does not spin the CPU, and optionally forgets past failures once a child has run
long enough (``reset_after_s``), so a line that runs for weeks does not use up its restarts
one rare crash at a time.

Unlike systemd, an exit by SIGTERM, SIGINT, SIGHUP or SIGPIPE counts as a failure: an orderly
stop is known to the owner and never reaches the policy, so any other signal means a node was
lost. Exit codes are those of :attr:`subprocess.Popen.returncode` (negative: killed by that
signal).
"""
from dataclasses import dataclass, field
import math

#: ``Restart=`` values (systemd's names): never, only after a failure, after any exit.
RESTART_NO = 'no'
RESTART_ON_FAILURE = 'on-failure'
RESTART_ALWAYS = 'always'
RESTART_MODES = (RESTART_NO, RESTART_ON_FAILURE, RESTART_ALWAYS)


@dataclass(frozen=True)
class Decision:
    """What to do after one exit.

    ``restart``: whether to start the child again; ``delay_s``: seconds to wait before doing
    so (None when not restarting); ``attempt``: the number of this restart in the current run
    of failures (1 for the first), 0 when not restarting; ``reason``: a short phrase for logs.
    """

    restart: bool
    delay_s: float | None
    attempt: int
    reason: str


def _check_seconds(name, value, allow_none=False, positive=False):
    if value is None and allow_none:
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f'{name} must be a number of seconds, got {value!r}')
    if not math.isfinite(value) or value < 0 or (positive and value == 0):
        bound = '> 0' if positive else '>= 0'
        raise ValueError(f'{name} must be finite and {bound} seconds, got {value!r}')


@dataclass(frozen=True)
class RespawnPolicy:
    """Respawn rules for one child; invalid values raise ValueError at construction.

    - ``restart``: ``'no'``, ``'on-failure'`` (exit code not in ``success_exit_codes``,
      or killed by any signal) or ``'always'``;
    - ``respawn_delay_s``: seconds before the first restart (launch's ``respawn_delay``,
      systemd's ``RestartSec=``), >= 0;
    - ``max_restarts``: restarts allowed in one run of failures, then the child is left dead;
      None for no limit (launch's ``respawn_max_retries=-1``); 0 with a restart mode other
      than ``'no'`` reports the first exit as a give-up;
    - ``backoff_factor``: each further restart waits this many times longer, >= 1
      (1: a fixed delay, as launch);
    - ``max_delay_s``: the cap on the delay (systemd's ``RestartMaxDelaySec=``), at least
      ``respawn_delay_s``;
    - ``reset_after_s``: a child that ran at least this many seconds before it exited starts a
      new run of failures (the first delay again, the full ``max_restarts`` again); None never
      forgets, as launch;
    - ``success_exit_codes``: exit codes that are not failures (systemd's
      ``SuccessExitStatus=``), default ``{0}``.
    """

    restart: str = RESTART_ON_FAILURE
    respawn_delay_s: float = 1.0
    max_restarts: int | None = 5
    backoff_factor: float = 2.0
    max_delay_s: float = 30.0
    reset_after_s: float | None = None
    success_exit_codes: frozenset = field(default=frozenset({0}))

    def __post_init__(self):
        """Validate every field; the message names the field and the bad value."""
        if self.restart not in RESTART_MODES:
            raise ValueError(f'restart must be one of {", ".join(RESTART_MODES)}, '
                             f'got {self.restart!r}')
        _check_seconds('respawn_delay_s', self.respawn_delay_s)
        _check_seconds('max_delay_s', self.max_delay_s)
        if self.max_delay_s < self.respawn_delay_s:
            raise ValueError(f'max_delay_s ({self.max_delay_s!r}) must be at least '
                             f'respawn_delay_s ({self.respawn_delay_s!r})')
        if self.max_restarts is not None and (
                isinstance(self.max_restarts, bool) or not isinstance(self.max_restarts, int)
                or self.max_restarts < 0):
            raise ValueError(f'max_restarts must be an integer >= 0 or None (no limit), '
                             f'got {self.max_restarts!r}')
        if (isinstance(self.backoff_factor, bool)
                or not isinstance(self.backoff_factor, (int, float))
                or not math.isfinite(self.backoff_factor) or self.backoff_factor < 1):
            raise ValueError(f'backoff_factor must be a finite number >= 1, '
                             f'got {self.backoff_factor!r}')
        _check_seconds('reset_after_s', self.reset_after_s, allow_none=True, positive=True)
        try:
            codes = frozenset(self.success_exit_codes)
        except TypeError:
            raise ValueError(f'success_exit_codes must be a collection of integers, '
                             f'got {self.success_exit_codes!r}') from None
        if not all(isinstance(c, int) and not isinstance(c, bool) for c in codes):
            raise ValueError(f'success_exit_codes must be integers, got {sorted(codes, key=str)}')
        # Frozen dataclass: a set or list given by the caller is stored as a frozenset, so the
        # policy stays hashable and nobody changes it afterwards.
        object.__setattr__(self, 'success_exit_codes', codes)

    @property
    def respawn(self) -> bool:
        """Whether this policy ever restarts (launch's ``respawn``)."""
        return self.restart != RESTART_NO

    def is_failure(self, exit_code: int) -> bool:
        """Whether ``exit_code`` (negative: a signal) is a failure for this policy."""
        return exit_code not in self.success_exit_codes

    def delay_s(self, attempt: int) -> float:
        """Seconds to wait before restart number ``attempt`` (1, 2, ...) of a run of failures."""
        if isinstance(attempt, bool) or not isinstance(attempt, int) or attempt < 1:
            raise ValueError(f'attempt must be an integer >= 1, got {attempt!r}')
        if self.respawn_delay_s == 0:
            return 0.0
        try:
            delay_s = self.respawn_delay_s * self.backoff_factor ** (attempt - 1)
        except OverflowError:  # a large attempt with a factor > 1: far beyond any cap
            return float(self.max_delay_s)
        return float(min(delay_s, self.max_delay_s))

    def decide(self, exit_code: int, attempts: int, uptime_s: float | None = None) -> Decision:
        """Decide about one unexpected exit.

        ``attempts``: restarts already made in the current run of failures; ``uptime_s``:
        seconds the child ran before this exit (None: unknown, never resets the run).
        An exit during an orderly stop must not be passed here: it is not a fault.
        """
        if isinstance(attempts, bool) or not isinstance(attempts, int) or attempts < 0:
            raise ValueError(f'attempts must be an integer >= 0, got {attempts!r}')
        if self.restart == RESTART_NO:
            return Decision(False, None, 0, 'respawn off')
        if self.restart == RESTART_ON_FAILURE and not self.is_failure(exit_code):
            return Decision(False, None, 0, f'clean exit (code {exit_code})')
        if (self.reset_after_s is not None and uptime_s is not None
                and uptime_s >= self.reset_after_s):
            attempts = 0
        if self.max_restarts is not None and attempts >= self.max_restarts:
            return Decision(False, None, 0, f'gave up after {attempts} restarts '
                                            f'(max_restarts={self.max_restarts})')
        attempt = attempts + 1
        return Decision(True, self.delay_s(attempt), attempt, f'respawn {attempt}')


#: The policy of ``--no-respawn``: an exit is reported, never restarted.
NO_RESPAWN = RespawnPolicy(restart=RESTART_NO)
