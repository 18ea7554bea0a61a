"""The line's health from heartbeats and per-sample answers (pure, no rclpy).

Two independent signs of a node's loss, whichever comes first:

* **heartbeat** (wall clock): every node beats on /diagnostics at the period the line's pace
  gives (tank_msgs_py.pace), and names it in each beat; one not heard for
  HEARTBEAT_MISSES of its own periods is STALE. This holds at any simulation speed and
  catches every node, the plant included (4 x 0.05 s = 0.2 s at x60). A beat that names no
  period (a tool's) is timed out on the default ``heartbeat_timeout_s``.
* **answers** (samples): the controllers that own the flows under the active structure
  (station i: q_i, station 1 also q_0; the MPC: q_0..q_N) must answer each sample. One that
  answered neither of the two samples before the current one is ERROR (see
  :meth:`LineHealth.new_sample`). At high speed this is faster than the heartbeat (two 10 s
  samples at x600 are 33 ms).

A node's own reported level (WARN, ERROR) is passed through. :meth:`LineHealth.states` gives
every expected node's state; the supervisor publishes it on every change.

Redundant pairs (tank_msgs_py.redundancy): a station's answers are its *slot's* (by the
setpoints' layout, tank_msgs_py.contract.setpoint_owner), whichever member drives, so a pair
whose standby drives misses no sample; the primary is seen lost by its heartbeat. Each
member's heartbeat says its role and whether it drives; :meth:`LineHealth.drivers` says who
drives each slot.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Dict, Iterable, List, Mapping, Optional, Sequence, Tuple

from tank_msgs_py.contract import (ERROR, HEARTBEAT_FASTEST_S, HEARTBEAT_PERIOD_KEY,
                                   MPC_NODE as MPC, OK, STALE, station_name, Structure)
from tank_msgs_py.pace import heartbeat_timeout_s as stale_after_s
from tank_msgs_py.redundancy import primary_of


def answering_nodes(structure: str, n_tanks: int) -> Tuple[str, ...]:
    """The nodes that must answer every sample under ``structure``."""
    if Structure(structure) is Structure.MPC:
        return (MPC,)
    return tuple(station_name(i) for i in range(1, n_tanks + 1))


@dataclass(frozen=True)
class NodeState:
    level: int
    message: str
    #: Wall time of the last heartbeat [s] (None: never heard).
    last_heard_s: Optional[float]
    #: Stamp of the last sample the node answered [s] (None: none, or not a controller).
    last_answer_t_s: Optional[float]
    #: Redundant pairs: the member's role ('primary' / 'standby') and whether it drives, as
    #: its last heartbeat said (None: not a pair member, or not heard).
    role: Optional[str] = None
    driving: Optional[bool] = None


def _period_s(text) -> Optional[float]:
    """A beat's announced period [s], or None (absent, or not a positive number)."""
    try:
        period = float(text)
    except (TypeError, ValueError):
        return None
    return period if period > 0 and period < float('inf') else None


class LineHealth:
    """Health of the expected nodes (see the module docstring)."""

    def __init__(self, expected: Sequence[str], n_tanks: int, dt_s: float,
                 missed_samples_error: int = 1,
                 heartbeat_timeout_s: float = stale_after_s(HEARTBEAT_FASTEST_S)):
        self.expected = tuple(expected)
        self.n_tanks = n_tanks
        self.dt_s = dt_s
        self.missed_samples_error = missed_samples_error
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self._heard: Dict[str, Tuple[float, int, str]] = {}
        #: Per node, the STALE timeout its last beat's period gives [s].
        self._timeouts: Dict[str, float] = {}
        self._roles: Dict[str, Tuple[str, bool]] = {}
        self._answers: Dict[str, float] = {}
        self._missed: Dict[str, int] = {}
        self._first_t_s: Optional[float] = None
        self._current_t_s: Optional[float] = None

    def heard(self, name: str, now_s: float, level: int = OK, message: str = '',
              values: Optional[Mapping[str, str]] = None) -> None:
        """A heartbeat of ``name`` at wall time ``now_s`` with its own level and values."""
        self._heard[name] = (now_s, level, message)
        period = _period_s((values or {}).get(HEARTBEAT_PERIOD_KEY))
        if period is not None:
            self._timeouts[name] = stale_after_s(period)
        if values and 'role' in values and 'driving' in values:
            self._roles[name] = (str(values['role']), str(values['driving']) == 'True')

    def answered(self, name: str, t_s: float) -> None:
        """``name`` published setpoints for sample ``t_s``.

        Only an answer to one of the two newest samples clears a miss: a restarted node
        that sends its last reply again (an old sample) has not caught up yet.
        """
        self._answers[name] = max(t_s, self._answers.get(name, t_s))
        if self._current_t_s is None or t_s >= self._current_t_s - 2.0 * self.dt_s - 1e-6:
            self._missed[name] = 0

    def new_sample(self, t_s: float, structure_of_previous: Optional[str]) -> None:
        """Sample ``t_s`` starts: count a miss for each answerer of the previous structure.

        An answer to the previous sample may still be in flight (DDS orders messages per
        writer, not across writers), so only a node that answered neither of the two samples
        before ``t_s`` has missed one: a node lost at sample k is ERROR at sample k+2.
        """
        if self._first_t_s is None:
            self._first_t_s = t_s
        self._current_t_s = t_s
        if structure_of_previous is None:
            return
        answering = answering_nodes(structure_of_previous, self.n_tanks)
        for name in self._missed:
            if name not in answering:
                # Not asked to answer (the line fell back from it, say): not missing any.
                # Its heartbeat decides; asked again, it counts from its answers again.
                self._missed[name] = 0
        for name in answering:
            # Before any answer, count from the first sample seen (as if answered just before).
            last = self._answers.get(name, self._first_t_s - self.dt_s)
            if last >= t_s - 2.0 * self.dt_s - 1e-6:
                self._missed[name] = 0
            else:
                self._missed[name] = self._missed.get(name, 0) + 1

    def state(self, name: str, now_s: float) -> NodeState:
        heard = self._heard.get(name)
        at = None if heard is None else heard[0]
        answer = self._answers.get(name)
        missed = self._missed.get(name, 0)
        role, driving = self._roles.get(name, (None, None))
        if missed >= self.missed_samples_error:
            return NodeState(ERROR, f'{missed} samples not answered', at, answer, role, driving)
        if heard is None:
            return NodeState(STALE, 'not heard yet', None, answer, role, None)
        _at, level, message = heard
        if now_s - at > self._timeouts.get(name, self.heartbeat_timeout_s):
            return NodeState(STALE, f'no heartbeat for {now_s - at:.2f} s', at, answer, role,
                             False)
        return NodeState(level, message or 'ok', at, answer, role, driving)

    def states(self, now_s: float) -> Dict[str, NodeState]:
        return {name: self.state(name, now_s) for name in self.expected}

    def drivers(self, now_s: float) -> Dict[str, List[str]]:
        """Per pair (its primary's name): the members whose live heartbeat says they drive."""
        out: Dict[str, List[str]] = {}
        for name in self.expected:
            state = self.state(name, now_s)
            if state.role is not None:
                out.setdefault(primary_of(name), [])
                if state.driving:
                    out[primary_of(name)].append(name)
        return out

    def controller_lost(self, now_s: float, owner: str, members: Sequence[str]
                        ) -> Optional[str]:
        """Why the controller ``owner`` is lost now (None: it is not), given the members
        that answer for it (its pair: ``owner`` and ``<owner>_standby``; or itself alone).

        Lost when it is ERROR (no member answered either of the two samples before the
        current one), or when every member's heartbeat is lost and the current sample is
        not answered. An answer to the current sample proves the controller alive whatever
        its beats say: under load a watcher sees a live member's beats late (the standby of
        a killed MPC, answering every sample, was seen 0.40 s after its last beat at x30,
        over its 0.4 s timeout, and the line fell back from a working MPC).
        """
        state = self.state(owner, now_s)
        if state.level == ERROR:
            return state.message
        if len(self.lost(now_s, members)) < len(members):
            return None
        answered = self._answers.get(owner)
        if (answered is not None and self._current_t_s is not None
                and answered >= self._current_t_s - 1e-6):
            return None
        return (f'no heartbeat of {", ".join(members)} and sample t = {self._current_t_s:g} s '
                f'not answered' if self._current_t_s is not None
                else f'no heartbeat of {", ".join(members)}')

    def lost(self, now_s: float, names: Iterable[str]) -> List[str]:
        """Which of ``names`` are lost now: ERROR, or STALE after having been heard."""
        out = []
        for name in names:
            state = self.state(name, now_s)
            if state.level == ERROR or (state.level == STALE and state.last_heard_s is not None):
                out.append(name)
        return out


#: A node's matched endpoints: ({subscribed topic: publishers matched},
#: {published topic: subscriptions matched}) (tank_msgs_py.ros_diagnostics.matched_endpoints).
Endpoints = Tuple[Mapping[str, int], Mapping[str, int]]


def unmatched_endpoints(reports: Mapping[str, Endpoints]) -> List[str]:
    """Every endpoint of these nodes that has not yet matched all its peers among them.

    Among the nodes of ``reports``, a topic has as many publishers as nodes that publish it
    and as many subscriptions as nodes that subscribe to it; each node's subscription must
    have matched at least that many publishers, and each publisher that many subscriptions,
    as the node's own participant sees it (more is fine: ``ros2 topic echo`` and the like).
    Returns one line per endpoint short of its peers, in node order; empty when all matched.
    """
    publishing = Counter(t for _subs, pubs in reports.values() for t in pubs)
    subscribing = Counter(t for subs, _pubs in reports.values() for t in subs)
    out = []
    for name, (subs, pubs) in reports.items():
        out += [f'{name} subscribes to {topic}: {n} of {publishing[topic]} publishers matched'
                for topic, n in sorted(subs.items()) if n < publishing[topic]]
        out += [f'{name} publishes {topic}: {n} of {subscribing[topic]} subscriptions matched'
                for topic, n in sorted(pubs.items()) if n < subscribing[topic]]
    return out
