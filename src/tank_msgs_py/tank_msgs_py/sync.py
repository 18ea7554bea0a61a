"""Assembling a sample from several stamped topics (pure, no rclpy).

DDS keeps the order of one publisher's messages on one topic, not across topics, so a node
that needs, say, the levels, the applied flows and the conditions of sample ``k`` stores
each part under the sample's stamp and acts when the parts are complete.
"""
from __future__ import annotations

from typing import Any, Dict, Iterable, Optional

from tank_msgs_py.codec import stamp_key


class SampleAssembler:
    """Parts of samples by stamp; ``complete(t)`` when every required part of t is in."""

    def __init__(self, required: Iterable[str], keep: int = 64):
        self.required = frozenset(required)
        self.keep = keep
        self._parts: Dict[int, Dict[str, Any]] = {}

    def add(self, part: str, t_s: float, value: Any) -> None:
        key = stamp_key(t_s)
        self._parts.setdefault(key, {})[part] = value
        if len(self._parts) > self.keep:
            for old in sorted(self._parts)[:len(self._parts) - self.keep]:
                del self._parts[old]

    def get(self, part: str, t_s: float) -> Optional[Any]:
        return self._parts.get(stamp_key(t_s), {}).get(part)

    def missing(self, t_s: float, required: Optional[Iterable[str]] = None) -> frozenset:
        have = self._parts.get(stamp_key(t_s), {})
        need = self.required if required is None else frozenset(required)
        return frozenset(p for p in need if p not in have)

    def complete(self, t_s: float, required: Optional[Iterable[str]] = None) -> bool:
        return not self.missing(t_s, required)

    def latest_stamp(self, part: str) -> Optional[float]:
        for key in sorted(self._parts, reverse=True):
            if part in self._parts[key]:
                return key / 1e6
        return None

    def drop_before(self, t_s: float) -> None:
        limit = stamp_key(t_s)
        for key in [k for k in self._parts if k < limit]:
            del self._parts[key]
