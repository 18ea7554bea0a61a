"""Which sample a controller answers, from stamped parts on several topics (pure, no rclpy).

DDS keeps the order of one publisher's messages on one topic, not across topics, so a node
that needs, say, the levels, the applied flows and the conditions of sample ``k`` stores each
part under the sample's stamp and acts when the parts are complete. A controller answers
the **newest** sample whose levels came in: after a restart, or when it fell behind, it joins
at the current sample instead of working through stale history.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, Iterable, Optional

from tank_msgs_py.codec import stamp_key

LEVELS, APPLIED, CONDITIONS = 'levels', 'applied', 'conditions'
#: What every controller needs of a sample: the plant's levels and applied flows, and the
#: supervisor's conditions.
LINE_PARTS = (LEVELS, APPLIED, CONDITIONS)


@dataclass(frozen=True)
class Idle:
    """Sample ``t_s`` is answered by another controller: publish nothing."""

    t_s: float


class SampleInbox:
    """Parts of samples by stamp, and the next sample to answer.

    ``add(part, t_s, value)`` stores a part; :meth:`next_sample` is the newest sample whose
    levels came in and that is not answered yet, once every part of ``required`` is there;
    :meth:`answered` marks it done. Only the last ``keep`` stamps are kept.
    """

    def __init__(self, required: Iterable[str] = LINE_PARTS, keep: int = 64):
        self.required = frozenset(required)
        self.keep = keep
        self._parts: Dict[int, Dict[str, Any]] = {}
        self._target: Optional[int] = None
        self._done: Optional[int] = None

    def add(self, part: str, t_s: float, value: Any) -> None:
        key = stamp_key(t_s)
        self._parts.setdefault(key, {})[part] = value
        if part == LEVELS and (self._done is None or key > self._done) and (
                self._target is None or key > self._target):
            self._target = key
        if len(self._parts) > self.keep:
            for old in sorted(self._parts)[:len(self._parts) - self.keep]:
                del self._parts[old]

    def get(self, part: str, t_s: float) -> Optional[Any]:
        return self._parts.get(stamp_key(t_s), {}).get(part)

    def missing(self, t_s: float) -> frozenset:
        have = self._parts.get(stamp_key(t_s), {})
        return frozenset(p for p in self.required if p not in have)

    def next_sample(self) -> Optional[float]:
        """Stamp [s] of the newest unanswered sample with all required parts, else None."""
        t_s = self.target()
        return t_s if t_s is not None and not self.missing(t_s) else None

    def target(self) -> Optional[float]:
        """Stamp [s] of the newest unanswered sample whose levels came in (complete or not)."""
        return None if self._target is None else self._target / 1e6

    def latest(self, part: str, t_s: float) -> Optional[Any]:
        """The newest ``part`` stamped at or before ``t_s`` (None: none kept)."""
        limit = stamp_key(t_s)
        for key in sorted(self._parts, reverse=True):
            if key <= limit and part in self._parts[key]:
                return self._parts[key][part]
        return None

    def answered(self, t_s: float) -> None:
        """Sample ``t_s`` is dealt with: wait for a newer one."""
        key = stamp_key(t_s)
        self._done = key if self._done is None else max(self._done, key)
        if self._target is not None and self._target <= self._done:
            self._target = None


class LineInputs:
    """Base of a controller's protocol: the plant's and supervisor's parts of each sample.

    Subclasses (a station, the MPC) decide in ``poll()`` what to do with a sample. With a
    ``timeout_s`` > 0 (real time), a sample whose levels and applied flows are in but whose
    conditions have not come ``timeout_s`` of wall time later (a dead or hung supervisor)
    goes on with the conditions in force: the newest received before it.
    """

    def __init__(self, timeout_s: float = 0.0):
        self.set_timeout(timeout_s)
        self.inbox = SampleInbox()
        self._ready_since: Optional[tuple] = None

    def line_sample(self, now_s: float):
        """(t_s, conditions, conditions_substituted) of the sample to answer, or None."""
        t_s = self.inbox.target()
        if t_s is None or self.inbox.get(LEVELS, t_s) is None \
                or self.inbox.get(APPLIED, t_s) is None:
            return None
        key = stamp_key(t_s)
        if self._ready_since is None or self._ready_since[0] != key:
            self._ready_since = (key, now_s)
        conditions = self.inbox.get(CONDITIONS, t_s)
        if conditions is not None:
            return t_s, conditions, False
        if self.overdue(now_s):
            conditions = self.inbox.latest(CONDITIONS, t_s)
            if conditions is not None:
                return t_s, conditions, True
        return None

    def set_timeout(self, timeout_s: float) -> None:
        """The deadline [s of wall time] from now on; 0: wait (lockstep)."""
        if not timeout_s >= 0.0:
            raise ValueError(f'timeout_s must be >= 0, got {timeout_s}')
        self.timeout_s = timeout_s

    def overdue(self, now_s: float) -> bool:
        """Real time: the current sample's own parts came ``timeout_s`` ago or more."""
        return (self.timeout_s > 0.0 and self._ready_since is not None
                and now_s - self._ready_since[1] >= self.timeout_s)

    def add_levels(self, t_s: float, levels_m) -> None:
        self.inbox.add(LEVELS, t_s, tuple(levels_m))

    def add_applied(self, t_s: float, flows_kg_min) -> None:
        self.inbox.add(APPLIED, t_s, tuple(flows_kg_min))

    def add_conditions(self, t_s: float, conditions) -> None:
        """Conditions of sample ``t_s`` (structure, tpm_setpoint, flow_maxima, level_setpoints)."""
        self.inbox.add(CONDITIONS, t_s, conditions)
