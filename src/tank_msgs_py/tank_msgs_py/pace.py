"""The line's pace, and every wall-clock timing a node derives from it (pure, no rclpy).

The plant publishes its pace latched on ``contract.PACE``: the sample period ``dt_s`` and
the simulation speed (``contract.LOCKSTEP_SPEED``, 0, in lockstep). Every node derives from
it, in this one place:

* its heartbeat period (:func:`heartbeat_period_s`) and the STALE timeout a watcher gives it
  (:func:`heartbeat_timeout_s`);
* its real-time deadlines (:func:`deadline_s`), fractions of a sample's wall time:
  ``neighbour_timeout_s`` (a station waits this long for a neighbour's demand before its
  substitute, StationProtocol rule 4), ``conditions_timeout_s`` (the MPC, for a sample's
  conditions) and ``takeover_s`` (a standby drives when its partner's answer is this late,
  tank_msgs_py.redundancy). In lockstep every deadline is 0: wait, as lockstep must.

A node started by hand with ``ros2 run`` therefore has the fault tolerance of one the start
script starts. A deadline given as a parameter (``-p takeover_s:=2.0``) overrides the pace;
the default, :data:`FROM_PACE`, takes it from the pace.
"""
from __future__ import annotations

import math
from typing import Optional, Tuple

from tank_msgs_py import contract

#: A deadline parameter's default: take the deadline from the line's pace.
FROM_PACE = -1.0
#: Each deadline as a fraction of the sample's wall time ``dt_s / speed``:
#: a neighbour's demand normally comes within a millisecond, and after half the sample it is
#: taken as lost, early enough for the plant's tick; a standby drives when its primary's
#: answer is missing 0.6 of the sample after the sample's inputs: its window (1.5 times as
#: long, tank_msgs_py.redundancy) closes before the plant's tick; the driver publishes within
#: half of it, and its answer has the other half to reach the standby.
DEADLINE_FRACTIONS = {'neighbour_timeout_s': 0.5, 'conditions_timeout_s': 0.5,
                      'takeover_s': 0.6}

#: (dt_s, speed) as on the PACE topic.
Pace = Tuple[float, float]


def sample_wall_s(pace: Optional[Pace]) -> Optional[float]:
    """Wall seconds per sample; None in lockstep or with no pace known."""
    if pace is None:
        return None
    dt_s, speed = pace
    if not (dt_s > 0 and speed > 0 and math.isfinite(dt_s) and math.isfinite(speed)):
        return None
    return dt_s / speed


def deadline_s(name: str, pace: Optional[Pace]) -> float:
    """The deadline ``name`` (a key of DEADLINE_FRACTIONS) [s of wall time]; 0 in lockstep."""
    sample = sample_wall_s(pace)
    return 0.0 if sample is None else DEADLINE_FRACTIONS[name] * sample


def resolve_deadline_s(name: str, value: float, pace: Optional[Pace]) -> float:
    """A deadline parameter's value in force: its own if given (>= 0), else the pace's."""
    return float(value) if value >= 0.0 else deadline_s(name, pace)


def heartbeat_period_s(pace: Optional[Pace] = None) -> float:
    """Heartbeat period [s of wall time] at ``pace``: contract.HEARTBEAT_BEATS_PER_SAMPLE
    beats per sample, between the fastest and slowest period; in lockstep, or with no pace
    known, contract.HEARTBEAT_UNPACED_S.
    """
    sample = sample_wall_s(pace)
    if sample is None:
        return contract.HEARTBEAT_UNPACED_S
    period = sample / contract.HEARTBEAT_BEATS_PER_SAMPLE
    return min(contract.HEARTBEAT_SLOWEST_S, max(contract.HEARTBEAT_FASTEST_S, period))


def heartbeat_timeout_s(period_s: float) -> float:
    """How long a node beating every ``period_s`` may go unheard before it is STALE [s]."""
    return contract.HEARTBEAT_MISSES * period_s
