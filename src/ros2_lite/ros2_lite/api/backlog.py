"""Show a late joiner the newest retained sample, not the oldest (``ros2 topic echo``).

A transient-local publisher hands a subscription that joins late every sample it retains,
oldest first (the tank line's streams keep 1000, for restarted nodes and late recorders).
For an operator asking "what is the value now", printing that backlog from its start shows
the past. :class:`NewestOfBacklog` holds the backlog back and releases only its newest
sample, then passes every later sample through:

* a sample is backlog if its source timestamp (the publisher's clock, ``MessageInfo``) is
  older than the moment the subscription was created;
* the backlog is over when the first newer sample arrives, or when no backlog sample came
  for ``gap_s`` (a latched topic that publishes rarely), or at the latest ``max_hold_s``
  after the first one (a publisher whose clock runs behind ours).

Pure: times are passed in (nanoseconds of the source clock, seconds of a monotonic clock).
"""

#: Depth of an echo's history with ``--backlog`` (no ``--qos-depth``): room for a whole backlog
#: (the tank line's streams retain 1000), where the preset's 5 would keep only the newest few.
BACKLOG_DEPTH = 1000
#: No backlog sample for this long [s]: the backlog is over (968 samples took 0.22 s here).
BACKLOG_GAP_S = 0.3
#: Hold backlog samples at most this long after the first [s].
BACKLOG_MAX_HOLD_S = 2.0


class NewestOfBacklog:
    """Filter of received samples: the newest of the backlog, then everything."""

    def __init__(self, joined_ns: int, gap_s: float = BACKLOG_GAP_S,
                 max_hold_s: float = BACKLOG_MAX_HOLD_S):
        self.joined_ns = joined_ns
        self.gap_s = gap_s
        self.max_hold_s = max_hold_s
        self.done = False
        self._held = None
        self._first_s = self._last_s = None

    def add(self, msg, source_ns: int, now_s: float) -> list:
        """What to show now of ``msg``, published at ``source_ns`` and received at ``now_s``."""
        if self.done:
            return [msg]
        if source_ns < self.joined_ns:
            self._held = msg
            self._last_s = now_s
            if self._first_s is None:
                self._first_s = now_s
            return self.poll(now_s)
        self.done = True
        return [m for m in (self._held, msg) if m is not None]

    def poll(self, now_s: float) -> list:
        """The held newest backlog sample once the backlog is over by time, else []."""
        if self.done or self._held is None:
            return []
        if now_s - self._last_s >= self.gap_s or now_s - self._first_s >= self.max_hold_s:
            self.done = True
            return [self._held]
        return []
