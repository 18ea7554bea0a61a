"""Which samples the alarm node judges, and with what (pure, no rclpy).

Unlike a controller, which answers the newest sample (tank_msgs_py.sync), the alarm system
judges **every** sample, in order: its delays count samples, and a skipped one would
restart its level estimates. A sample is judged once its levels, its delivered flows and its
conditions are in. DDS orders messages per publisher, not across topics, so a later sample's
parts may come first: they wait. The supervisor's conditions are the one part another node
makes: a sample whose conditions have not come by the time ``CONDITIONS_WAIT_SAMPLES`` later
samples have their levels and flows is judged with the conditions in force (the newest
judged), and the supervisor counts as lost until its conditions come again. A sample whose
levels or flows never come (lost with a restarted plant) is passed over once a later sample is
complete. :func:`judge_ready` judges the samples ready, and the supervisor's loss, with the
line's alarms (tank_alarms.line_alarms).
"""
from __future__ import annotations

from typing import Any, Dict, Iterator, List, Optional, Tuple

from tank_msgs_py.codec import stamp_key
from tank_msgs_py.contract import OK, STALE, SUPERVISOR_NODE
from tank_msgs_py.sync import APPLIED, CONDITIONS, LEVELS

#: Samples with their plant parts in that a missing conditions message waits for.
CONDITIONS_WAIT_SAMPLES = 2
#: Stamps kept at most (older ones are dropped).
KEEP = 64


class AlarmInbox:
    """Parts of samples by stamp; :meth:`ready` yields the samples to judge, in order."""

    def __init__(self, dt_s: float):
        self.dt_s = float(dt_s)
        self._parts: Dict[int, Dict[str, Any]] = {}
        self._stamps: Dict[int, float] = {}
        #: The sample index last judged (None: none yet).
        self.last_k: Optional[int] = None
        self.conditions_in_force = None
        #: The supervisor's conditions are overdue (module docstring).
        self.supervisor_lost = False

    def add(self, part: str, t_s: float, value: Any) -> None:
        k = round(stamp_key(t_s) / stamp_key(self.dt_s))
        if self.last_k is not None and k <= self.last_k:
            return   # judged already (a repeat after a restart)
        self._parts.setdefault(k, {})[part] = value
        self._stamps[k] = t_s
        for old in sorted(self._parts)[:-KEEP]:
            del self._parts[old], self._stamps[old]

    def _plant_parts(self, k: int) -> bool:
        have = self._parts.get(k, {})
        return LEVELS in have and APPLIED in have

    def ready(self) -> Iterator[Tuple[float, Any, Any, Any]]:
        """(t_s, levels, applied flows, conditions) of each sample to judge now, in order."""
        while self._parts:
            k = min(self._parts)
            have = self._parts[k]
            later_complete = [j for j in self._parts if j > k and self._plant_parts(j)]
            if not self._plant_parts(k):
                if later_complete:
                    del self._parts[k], self._stamps[k]   # passed over
                    continue
                return
            conditions = have.get(CONDITIONS)
            if conditions is not None:
                self.supervisor_lost = False
            elif len(later_complete) >= CONDITIONS_WAIT_SAMPLES \
                    and self.conditions_in_force is not None:
                self.supervisor_lost = True
                conditions = self.conditions_in_force
            else:
                return
            t_s = self._stamps.pop(k)
            del self._parts[k]
            self.last_k, self.conditions_in_force = k, conditions
            yield t_s, have[LEVELS], have[APPLIED], conditions

    def state(self) -> dict:
        return {'last_k': self.last_k}

    def restore(self, saved: dict) -> None:
        self.last_k = saved['last_k']


def judge_ready(alarms, inbox: AlarmInbox) -> Tuple[int, List[dict]]:
    """Judge each sample ``inbox`` has ready with ``alarms`` (a LineAlarms), then the
    supervisor's health: STALE while its conditions are overdue (``node_lost:supervisor``).
    How many samples were judged, and the alarms' state changes (events)."""
    judged, events = 0, []
    for t_s, readings, applied, conditions in inbox.ready():
        judged += 1
        events += alarms.sample(t_s, readings, applied, conditions)
        events += alarms.health({SUPERVISOR_NODE: STALE if inbox.supervisor_lost else OK},
                                {SUPERVISOR_NODE: 'no conditions'})
    return judged, events
