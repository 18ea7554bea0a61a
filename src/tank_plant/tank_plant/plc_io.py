"""The plant node's I/O with a PLC, as rules (pure, no asyncua, no rclpy).

The plant node's OPC UA backend (tank_plant.plc_client does the session) is a hardware
interface in ros2_control's sense: each sample it *reads* the PLC (levels with their status
codes, delivered flows, the PLC's clock) and *writes* the setpoints. What is pure is here:

* :func:`quality_of`: an OPC UA status code's severity as the reading's quality
  (contract.READING_*): Good, Uncertain, Bad (a Bad reading carries no level: NaN);
* :class:`PlcSampler`: when a sample is due. The PLC runs on its own clock (``SimTime``);
  sample ``k`` is due once SimTime reaches ``k dt``, and it is stamped ``k dt``: /clock, the
  supervisor's scenario and the stations follow the PLC. Samples the line did not see (the
  link was down) are skipped, not replayed;
* :class:`LinkWatch`: the link's state (``connecting``, ``active``, ``lost``): a read that
  fails, or no fresh read for :data:`STALE_SAMPLES` sample periods of wall time, is a lost
  link, reported by the plant's heartbeat within two samples (issue 18), as a dead node is;
* :class:`ReturnHold`: after the link comes back, the line's next sample waits until the
  PLC has taken the line's setpoints again (see its docstring);
* :class:`PlcFeed`: the per-poll rule over those three: what one poll of the link (a read,
  or none) makes the node do (log a loss, rewrite the setpoints, publish sample ``k``);
* :class:`Backoff`: the reconnect attempts' delays (doubling, capped);
* :func:`plc_credentials`: the session's user and password (a file or the environment).
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Mapping, Optional, Sequence, Tuple

import yaml

from tank_msgs_py import contract

#: OPC UA StatusCode severity (the top two bits, IEC 62541-4 7.39).
_SEVERITY_SHIFT = 30
#: A link with no fresh read for this many sample periods (wall time) is lost.
STALE_SAMPLES = 1.5
#: Connection states (ros2_control's hardware lifecycle, as the diagnostics name them).
CONNECTING, ACTIVE, LOST = 'connecting', 'active', 'lost'
#: The PLC's mode while its watchdog holds the safe state (its Status.Mode).
PLC_RUN, PLC_SAFE = 'run', 'safe'
#: Credentials of the PLC session, when no credentials file is given.
USER_VARIABLE, PASSWORD_VARIABLE = 'TANK_PLC_USER', 'TANK_PLC_PASSWORD'


def plc_poll_s(sample_period_s: float) -> float:
    """How often the PLC is read [wall s]: ten times a sample, 5 ms to 0.5 s."""
    return min(0.5, max(0.005, sample_period_s / 10.0))


def quality_of(status_code: int) -> int:
    """contract.READING_GOOD / _UNCERTAIN / _BAD for an OPC UA status code's value."""
    severity = (int(status_code) >> _SEVERITY_SHIFT) & 0b11
    if severity == 0:
        return contract.READING_GOOD
    if severity == 1:
        return contract.READING_UNCERTAIN
    return contract.READING_BAD


@dataclass(frozen=True)
class PlcRead:
    """One read of the PLC: every value of one of its scans."""

    sim_time_s: float
    levels_m: Tuple[float, ...]
    #: contract.READING_* per tank (a Bad reading's level is NaN).
    qualities: Tuple[int, ...]
    delivered_kg_min: Tuple[float, ...]
    #: The PLC's true levels (simulators only), else None.
    true_levels_m: Optional[Tuple[float, ...]] = None
    #: The PLC's own mode ('run', 'safe'), if mapped.
    mode: Optional[str] = None
    #: The link's count of setpoint writes the PLC had taken when this read was sent (a
    #: session reads and writes in turn: a read counts the writes done before it).
    writes: int = 0

    @classmethod
    def of(cls, sim_time_s: float, levels: Sequence[Tuple[float, int]],
           delivered_kg_min: Sequence[float], true_levels_m: Optional[Sequence[float]] = None,
           mode: Optional[str] = None, writes: int = 0) -> 'PlcRead':
        """From (value, status code) per tank: a Bad reading, or a value that is no number,
        is NaN with quality Bad."""
        values, qualities = [], []
        for value, status in levels:
            quality = quality_of(status)
            number = _number(value)
            if quality == contract.READING_BAD or number is None:
                values.append(math.nan)
                qualities.append(contract.READING_BAD)
            else:
                values.append(number)
                qualities.append(quality)
        flows = tuple(math.nan if _number(q) is None else float(q) for q in delivered_kg_min)
        truth = None if true_levels_m is None else tuple(
            math.nan if _number(h) is None else float(h) for h in true_levels_m)
        return cls(float(sim_time_s), tuple(values), tuple(qualities), flows, truth, mode,
                   int(writes))

    @property
    def known_levels_m(self) -> Tuple[float, ...]:
        """The true levels where the PLC gives them, else the readings."""
        return self.true_levels_m if self.true_levels_m is not None else self.levels_m


def _number(value) -> Optional[float]:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    value = float(value)
    return value if math.isfinite(value) else None


class PlcSampler:
    """Which sample a read of the PLC makes due (module docstring)."""

    def __init__(self, dt_s: float):
        self.dt_s = float(dt_s)
        #: The last sample published (None: none yet).
        self.k: Optional[int] = None
        #: Samples the line skipped (the PLC's clock passed them while the link was down).
        self.skipped = 0

    def due(self, sim_time_s: float) -> Optional[int]:
        """The sample to publish for a read at ``sim_time_s`` (None: the last one still)."""
        k = int(math.floor(sim_time_s / self.dt_s + 1e-9))
        if self.k is not None and k <= self.k:
            return None
        if self.k is not None:
            self.skipped += k - self.k - 1
        self.k = k
        return k


class ReturnHold:
    """After a loss, the line's next sample waits for the PLC to run on its setpoints again.

    Back after a loss the plant node rewrites the setpoints it last applied (bumpless). A
    PLC whose watchdog tripped meanwhile (a cut or a hang longer than it, or a reboot) is in
    its safe state until that write lands: reads from before it deliver the closed valves,
    and stations that tracked those would restart from 0 while the node has just reopened
    the valves to the old setpoints (the levels held while they were closed: the old
    operating point is still the right one). So no sample is taken from a read sent before
    the PLC took a write after the return (:attr:`PlcRead.writes`), nor from the first read
    after it (its delivered flows may be the scan before the write's), nor from a read in
    the safe state; the next read, a scan on the rewritten setpoints, is the sample. If the
    PLC does not take them within ``timeout_s`` of wall time (a refused write), the line
    goes on with what it delivers.
    """

    def __init__(self):
        self._until_s: Optional[float] = None
        self._writes = 0
        self._run_from_s: Optional[float] = None

    def arm(self, now_s: float, timeout_s: float, writes: int) -> None:
        """Back at wall time ``now_s``, the link having done ``writes`` writes before the
        rewrite of the setpoints."""
        self._until_s = float(now_s) + float(timeout_s)
        self._writes = int(writes)
        self._run_from_s = None

    def holds(self, read: PlcRead, now_s: float) -> bool:
        """Whether ``read`` (taken at wall time ``now_s``) must not be sampled yet."""
        if self._until_s is None:
            return False
        if now_s >= self._until_s:
            self._until_s = None
            return False
        if read.writes <= self._writes or (read.mode is not None and read.mode != PLC_RUN):
            self._run_from_s = None
            return True
        if self._run_from_s is None:
            self._run_from_s = read.sim_time_s
            return True
        if read.sim_time_s > self._run_from_s:
            self._until_s = None
            return False
        return True


class LinkWatch:
    """The link's state from its reads (wall time [s], e.g. time.monotonic())."""

    def __init__(self, sample_period_s: float):
        self.state = CONNECTING
        self.reason = 'not connected yet'
        self.sample_period_s = float(sample_period_s)
        self._last_read_s: Optional[float] = None
        #: Times it was lost (and reconnected).
        self.losses = 0

    @property
    def stale_after_s(self) -> float:
        return STALE_SAMPLES * self.sample_period_s

    def read(self, now_s: float) -> bool:
        """A fresh read arrived; whether the link came (back) up with it."""
        self._last_read_s = now_s
        came_up = self.state != ACTIVE
        self.state, self.reason = ACTIVE, 'connected'
        return came_up

    def failed(self, reason: str) -> bool:
        """The session failed (refused, closed, timed out); whether that lost the link."""
        was_active = self.state == ACTIVE
        if was_active:
            self.losses += 1
        self.state = LOST if was_active or self.state == LOST else CONNECTING
        self.reason = reason
        return was_active

    def check(self, now_s: float) -> bool:
        """No fresh read for :attr:`stale_after_s`: the link is lost; whether it just was."""
        if self.state == ACTIVE and self._last_read_s is not None and \
                now_s - self._last_read_s > self.stale_after_s:
            return self.failed(f'no answer from the PLC for {now_s - self._last_read_s:.2f} s '
                               f'({STALE_SAMPLES:g} samples)')
        return False


@dataclass(frozen=True)
class FeedAction:
    """What the plant node does after one poll of the link (:meth:`PlcFeed.poll`)."""

    #: The link was just lost (no fresh read for too long): why ('' if it was not).
    lost: str = ''
    #: The link is back after a loss: rewrite the setpoints last applied, now (bumpless).
    back: bool = False
    #: The PLC's mode went to its safe state (``entered_safe``) or out of it (``left_safe``).
    entered_safe: bool = False
    left_safe: bool = False
    #: The read is sample ``sample`` (stamped ``sample x dt`` [s]); None: no sample is due.
    sample: Optional[int] = None
    #: The read this poll took (None: none arrived).
    read: Optional[PlcRead] = None


class PlcFeed:
    """Which read of the PLC becomes the line's sample ``k``, one poll at a time.

    In this order: the link's state (:class:`LinkWatch`; back after a loss, the hold is
    armed), the PLC's mode, the hold after a return (:class:`ReturnHold`), whether the line
    samples at all (before its start the PLC runs on its own, as a plant does before its
    control is switched on: the line's first sample is the one due at the start), then the
    PLC's clock (:class:`PlcSampler`). The node does the I/O :class:`FeedAction` names.
    """

    def __init__(self, dt_s: float, sample_period_s: float):
        self.watch = LinkWatch(sample_period_s)
        self.hold = ReturnHold()
        self.sampler = PlcSampler(dt_s)
        #: The PLC's mode in its newest read (None: none yet, or not mapped).
        self.mode: Optional[str] = None

    def poll(self, taken: Optional[Tuple[float, PlcRead]], now_s: float, writes: int,
             sampling: bool) -> FeedAction:
        """One poll at wall time ``now_s`` [s].

        ``taken`` is the newest read with the wall time it arrived [s] (None: no new one);
        ``writes`` the link's count of setpoint writes so far (a rewrite on a return comes
        after them); ``sampling`` whether the line takes samples (started, not at its end).
        """
        if taken is None:
            lost = self.watch.check(now_s)
            return FeedAction(lost=self.watch.reason if lost else '')
        wall_s, read = taken
        back = self.watch.read(wall_s) and self.watch.losses > 0
        if back:
            self.hold.arm(wall_s, self.watch.sample_period_s, writes)
        was, self.mode = self.mode, read.mode
        entered = read.mode != was and read.mode == PLC_SAFE
        left = read.mode != was and not entered and was == PLC_SAFE
        held = self.hold.holds(read, wall_s)
        sample = self.sampler.due(read.sim_time_s) if sampling and not held else None
        return FeedAction('', back, entered, left, sample, read)


class Backoff:
    """Reconnect delays [s]: ``first``, doubling up to ``cap``; :meth:`reset` on success."""

    def __init__(self, first_s: float = 0.1, cap_s: float = 2.0):
        self.first_s, self.cap_s = float(first_s), float(cap_s)
        self.attempts = 0

    def next_delay_s(self) -> float:
        delay = min(self.cap_s, self.first_s * 2.0 ** self.attempts)
        self.attempts += 1
        return delay

    def reset(self) -> None:
        self.attempts = 0


class CredentialsError(ValueError):
    """A credentials file that cannot be used (the message names it and says why)."""


def plc_credentials(path: str, environ: Mapping[str, str]) -> Tuple[Optional[str],
                                                                    Optional[str]]:
    """(user, password) of the PLC session: from ``path`` (YAML {user, password}) or the
    environment (never from argv, where every process of the machine can read them)."""
    if not path:
        return environ.get(USER_VARIABLE) or None, environ.get(PASSWORD_VARIABLE)
    try:
        with open(path) as stream:
            data = yaml.safe_load(stream)
    except (OSError, yaml.YAMLError) as exc:
        raise CredentialsError(f'credentials_file {path}: {exc}') from None
    if not isinstance(data, dict) or not isinstance(data.get('user'), str) or \
            not isinstance(data.get('password'), str):
        raise CredentialsError(f'credentials_file {path}: needs user: NAME and password: '
                               'SECRET')
    return data['user'], data['password']
