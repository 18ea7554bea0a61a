"""Fault bookkeeping of a run: when a node was lost, seen lost, and back (pure).

The start script feeds it what it observes: the process watch (a child exited: ``lost``;
respawned: ``restarted``) and the line's health as computed from /diagnostics and the
answers (tank_supervisor.health: ``health``). Times are the simulated time of the newest
sample when the observation was made; :meth:`FaultLog.as_list` gives them in minutes for
``metrics.json`` (``faults``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Optional

#: Health level of a node that is fine (diagnostic_msgs OK).
OK_LEVEL = 0


@dataclass
class Fault:
    node: str
    lost_t_s: float
    detected_t_s: Optional[float] = None
    restarted_t_s: Optional[float] = None
    recovered_t_s: Optional[float] = None
    #: Wall time [s] of the loss and of its detection (time.monotonic(): the same clock in
    #: every process of the machine, so a fault injector can measure the latency).
    lost_wall_s: Optional[float] = None
    detected_wall_s: Optional[float] = None
    #: Its process exited (else the health saw it unwell: hung, or too slow).
    exited: bool = True


class FaultLog:
    """Faults in the order they happened; a node has at most one open fault."""

    def __init__(self, watched_by_health=()):
        #: Nodes whose loss and recovery the health shows (others: the process watch).
        self.watched = frozenset(watched_by_health)
        self.faults: List[Fault] = []
        self._open: Dict[str, Fault] = {}

    def lost(self, node: str, t_s: float, wall_s: Optional[float] = None,
             exited: bool = True) -> None:
        """``node`` is lost: its process exited (``exited``) or the health says so."""
        fault = self._open.get(node)
        if fault is not None:
            if not exited or fault.exited:
                return
            # It was seen unwell before; now it is gone: a new fault from here.
            del self._open[node]
        fault = Fault(node, t_s, lost_wall_s=wall_s, exited=exited)
        if node not in self.watched:
            fault.detected_t_s, fault.detected_wall_s = t_s, wall_s
        self.faults.append(fault)
        self._open[node] = fault

    def restarted(self, node: str, t_s: float) -> None:
        fault = self._open.get(node)
        if fault is not None:
            fault.restarted_t_s = t_s
            if node not in self.watched:
                fault.recovered_t_s = t_s
                del self._open[node]

    def health(self, node: str, level: int, t_s: float, wall_s: Optional[float] = None
               ) -> None:
        """The health's level of ``node``: a non-OK level detects, OK after a restart heals."""
        if level != OK_LEVEL and node in self.watched and node not in self._open:
            # Seen lost before the process watch noticed (a hung node has not exited).
            self.lost(node, t_s, wall_s, exited=False)
        fault = self._open.get(node)
        if fault is None or node not in self.watched:
            return
        if level != OK_LEVEL and fault.detected_t_s is None:
            fault.detected_t_s, fault.detected_wall_s = t_s, wall_s
        elif level == OK_LEVEL and fault.detected_t_s is not None:
            fault.recovered_t_s = t_s
            del self._open[node]

    def as_list(self) -> List[dict]:
        def minutes(t_s):
            return None if t_s is None else t_s / 60.0
        out = []
        for f in self.faults:
            latency = (None if f.detected_wall_s is None or f.lost_wall_s is None
                       else 1000.0 * max(0.0, f.detected_wall_s - f.lost_wall_s))
            out.append({'node': f.node, 'exited': f.exited, 'lost_t_min': minutes(f.lost_t_s),
                        'detected_t_min': minutes(f.detected_t_s),
                        'recovered_t_min': minutes(f.recovered_t_s),
                        'restarted_t_min': minutes(f.restarted_t_s),
                        'detection_latency_ms': latency,
                        'detected_monotonic_s': f.detected_wall_s})
        return out
