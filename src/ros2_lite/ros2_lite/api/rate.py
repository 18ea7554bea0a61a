"""Publishing-rate statistics of ``ros2 topic hz`` (ros2cli's ROSTopicHz, without the node).

Receive times are given in nanoseconds (ROS time, or wall time with ``--wall-time``), so the
statistics can be fed synthetic times in tests.
"""
from collections import deque
from dataclasses import dataclass
import math

DEFAULT_WINDOW_SIZE = 10000
_PRINT_PERIOD_NS = 10**9


@dataclass(frozen=True)
class RateStats:
    """Statistics over the intervals in the window (seconds, and Hz for the rate)."""

    rate: float
    min_delta: float
    max_delta: float
    std_dev: float
    window: int

    def format(self) -> str:
        """Return ros2cli's two lines: ``average rate: X`` and the tab-indented details."""
        return (f'average rate: {self.rate:.3f}\n'
                f'\tmin: {self.min_delta:.3f}s max: {self.max_delta:.3f}s '
                f'std dev: {self.std_dev:.5f}s window: {self.window}')


class RateMeter:
    """Collect message receive times; report statistics at most once per second of them."""

    def __init__(self, window_size: int = DEFAULT_WINDOW_SIZE):
        """Keep the last ``window_size`` intervals between messages."""
        self.window_size = window_size
        self._intervals: deque[int] = deque(maxlen=window_size if window_size > 0 else None)
        self._last_ns: int | None = None
        self._last_reported_ns = 0

    def add(self, now_ns: int) -> bool:
        """Record a message received at ``now_ns``; return False if it was ignored.

        A clock at zero (sim time before /clock) is ignored and one going backwards (a bag
        replayed in a loop) restarts the statistics from this message, as ros2cli does.
        """
        if now_ns == 0:
            self.reset()
            return False
        if self._last_ns is not None and now_ns < self._last_ns:
            self.reset()
        if self._last_ns is not None:
            self._intervals.append(now_ns - self._last_ns)
        self._last_ns = now_ns
        return True

    def reset(self):
        """Forget every interval (used when time resets)."""
        self._intervals.clear()
        self._last_ns = None
        self._last_reported_ns = 0

    def statistics(self) -> RateStats | None:
        """Return the statistics of the current window (None before two messages)."""
        if not self._intervals:
            return None
        intervals = self._intervals
        n = len(intervals)
        mean = sum(intervals) / n
        std_dev = math.sqrt(sum((x - mean) ** 2 for x in intervals) / n)
        return RateStats(rate=1e9 / mean if mean > 0 else 0.0,
                         min_delta=min(intervals) * 1e-9, max_delta=max(intervals) * 1e-9,
                         std_dev=std_dev * 1e-9, window=n)

    def report(self) -> RateStats | None:
        """Return the statistics if a second (of message time) passed since the last report.

        As in ros2cli, the first report waits for one second after the first interval.
        """
        if not self._intervals:
            return None
        if self._last_reported_ns == 0:
            self._last_reported_ns = self._last_ns
            return None
        if self._last_ns < self._last_reported_ns + _PRINT_PERIOD_NS:
            return None
        self._last_reported_ns = self._last_ns
        return self.statistics()
