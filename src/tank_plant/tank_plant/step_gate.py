"""When the plant may integrate a sample, and with which setpoints (pure, no rclpy).

The plant publishes sample ``k`` (levels h(t_k), the flows delivered before it) and then
integrates ``[t_k, t_k + dt)`` with the conditions, the disturbances (the true flow maxima
and leaks, measured or not) and the flow setpoints stamped ``t_k``. The
:class:`StepGate` is fed those messages and the wall clock's ticks and says, on
:meth:`~StepGate.poll`, what the plant does now:

* ``None``: wait;
* :class:`Step`: integrate with these conditions and setpoints;
* :class:`Timeout` (lockstep only): no complete answer within the timeout; it names who
  is missing.

``lockstep``
    step as soon as the conditions, the disturbances and a setpoint for every flow of
    sample k are in: a run
    is deterministic and as fast as the nodes answer.
``realtime``
    step on the wall clock's tick for sample k once its answers are in; at the next tick
    at the latest, with the newest conditions and disturbances and, for a flow without a
    setpoint of sample
    k, the last one it had (the pace holds whatever a node does).

Stale commands (ros2_control's command timeout): a flow whose newest setpoint is more than
``command_timeout_samples`` samples old takes its fail action: hold the last setpoint
(``fail_flows_kg_min`` empty, the default: fail-last), or the configured safe value. Every
step says which flows were stale and which timed out; :attr:`StepGate.stale_samples` counts,
per flow, the samples integrated without a fresh setpoint.

Exactly one driver per valve: setpoints name their publisher (a station, its hot standby,
the MPC); :attr:`StepGate.conflicting_samples` counts, per flow, the samples in which that
flow's setpoints came from more than one publisher (a split brain; the newest one is used).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

from tank_msgs_py.codec import stamp_key
from tank_msgs_py.contract import Structure

LOCKSTEP, REALTIME = 'lockstep', 'realtime'
MODES = (LOCKSTEP, REALTIME)


@dataclass(frozen=True)
class Step:
    """Integrate the current sample with these inputs."""

    #: Conditions stamped at (realtime: at or before) the sample; None: none received yet.
    conditions: object
    setpoints: Tuple[float, ...]
    #: Flows that had no setpoint for this sample (their last one was used).
    late_flows: Tuple[int, ...] = ()
    #: Flows past the command timeout (their fail action was applied).
    timed_out_flows: Tuple[int, ...] = ()
    #: Disturbances (true flow maxima, leaks) stamped likewise; None: none received yet.
    disturbances: object = None
    #: Flows whose setpoints for this sample came from two or more publishers (a split
    #: brain): ((flow index, (publisher, ...)), ...), the publishers sorted.
    conflicts: Tuple[Tuple[int, Tuple[str, ...]], ...] = ()


@dataclass(frozen=True)
class Timeout:
    """Lockstep: the sample was not answered within the timeout."""

    message: str


class StepGate:
    """The plant's step rule for ``n_flows`` flows (see the module docstring)."""

    def __init__(self, n_flows: int, mode: str, initial_setpoints: Sequence[float],
                 lockstep_timeout_s: float = 10.0, command_timeout_samples: int = 3,
                 fail_flows_kg_min: Sequence[float] = ()):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
        if len(initial_setpoints) != n_flows:
            raise ValueError(f'need {n_flows} initial setpoints, got {len(initial_setpoints)}')
        if fail_flows_kg_min and len(fail_flows_kg_min) != n_flows:
            raise ValueError(f'fail_flows_kg_min needs {n_flows} values (or none: hold), got '
                             f'{len(fail_flows_kg_min)}')
        if command_timeout_samples < 1:
            raise ValueError(f'command_timeout_samples must be >= 1, got '
                             f'{command_timeout_samples}')
        self.n_flows = n_flows
        self.mode = mode
        self.command_timeout_samples = command_timeout_samples
        self.fail_flows = tuple(float(q) for q in fail_flows_kg_min) or None
        #: Per flow: samples in a row, and in all, integrated without a fresh setpoint.
        self.stale_run = [0] * n_flows
        self.stale_samples = [0] * n_flows
        #: Per flow: samples whose setpoints came from two or more publishers.
        self.conflicting_samples = [0] * n_flows
        self._publishers: Dict[int, Dict[int, set]] = {}
        self.timeout_s = lockstep_timeout_s
        self.t_s: Optional[float] = None
        #: The key of the first sample whose answers are taken: those of earlier ones are
        #: past, also while no sample is published (between a step and the next sample, at
        #: the end of a run, for a restarted plant before it publishes again).
        self._open_from = 0
        self._published_at_s = 0.0
        self._setpoints: Dict[int, Dict[int, float]] = {}
        self._conditions: Dict[int, object] = {}
        self._disturbances: Dict[int, object] = {}
        self.last_setpoints: List[float] = [float(q) for q in initial_setpoints]
        self._due = False       # realtime: the tick of the current sample came
        self._forced = False    # realtime: the next tick came too

    # --- inputs -------------------------------------------------------------------------

    def sample_published(self, t_s: float, now_s: float) -> None:
        """The plant published sample ``t_s`` at wall time ``now_s`` [s]."""
        self.t_s = t_s
        self._open_from = max(self._open_from, stamp_key(t_s))
        self._published_at_s = now_s

    def resume_at(self, t_s: float) -> None:
        """A restarted plant continues at sample ``t_s``: answers to earlier samples (the
        latched backlog of every writer) are past, before the sample is published."""
        self._open_from = stamp_key(t_s)

    def add_conditions(self, t_s: float, conditions) -> None:
        self._conditions[stamp_key(t_s)] = conditions

    def add_disturbances(self, t_s: float, disturbances) -> None:
        self._disturbances[stamp_key(t_s)] = disturbances

    def add_setpoints(self, t_s: float, first: int, flows: Sequence[float],
                      publisher: str = '') -> bool:
        """Setpoints of q_first.. for sample ``t_s`` from ``publisher``; whether they were
        taken (those of past samples are dropped)."""
        key = stamp_key(t_s)
        if key < self._open_from:
            return False
        slot = self._setpoints.setdefault(key, {})
        publishers = self._publishers.setdefault(key, {})
        for j, q in enumerate(flows, start=first):
            slot[j] = float(q)
            publishers.setdefault(j, set()).add(publisher)
        return True

    def tick(self) -> None:
        """Real time: the wall clock says the current sample is due."""
        if self._due:
            self._forced = True
        self._due = True

    # --- the decision -------------------------------------------------------------------

    def poll(self, now_s: float):
        """Step, Timeout or None (see the module docstring)."""
        if self.t_s is None:
            return None
        key = stamp_key(self.t_s)
        conditions = self._conditions.get(key)
        disturbances = self._disturbances.get(key)
        slot = self._setpoints.get(key, {})
        complete = (conditions is not None and disturbances is not None
                    and len(slot) == self.n_flows)
        if self.mode == LOCKSTEP:
            if complete:
                return self._step(conditions, slot, disturbances)
            if now_s - self._published_at_s > self.timeout_s:
                return Timeout(self.describe_missing())
            return None
        if not self._due:
            return None
        if complete:
            return self._step(conditions, slot, disturbances)
        if self._forced:
            return self._step(self.conditions_in_force(), slot, self.disturbances_in_force())
        return None

    def conditions_in_force(self):
        """The newest conditions stamped at or before the current sample (None if none)."""
        return _in_force(self._conditions, stamp_key(self.t_s))

    def disturbances_in_force(self):
        """The newest disturbances stamped at or before the current sample (None if none)."""
        return _in_force(self._disturbances, stamp_key(self.t_s))

    def _step(self, conditions, slot, disturbances) -> Step:
        late = tuple(j for j in range(self.n_flows) if j not in slot)
        for j in range(self.n_flows):
            self.stale_run[j] = self.stale_run[j] + 1 if j in late else 0
            self.stale_samples[j] += j in late
        conflicts = tuple((j, tuple(sorted(publishers))) for j, publishers in sorted(
            self._publishers.get(stamp_key(self.t_s), {}).items()) if len(publishers) > 1)
        for j, _publishers in conflicts:
            self.conflicting_samples[j] += 1
        timed_out = tuple(j for j in late if self.stale_run[j] > self.command_timeout_samples)
        held = [slot.get(j, self.last_setpoints[j]) for j in range(self.n_flows)]
        # The last fresh setpoints are kept apart from the fail action, so a flow that times
        # out and comes back resumes from what its controller asked, not the safe value.
        self.last_setpoints = list(held)
        setpoints = tuple(self.fail_flows[j] if self.fail_flows is not None and j in timed_out
                          else q for j, q in enumerate(held))
        done = stamp_key(self.t_s)
        self._open_from = done + 1
        self._setpoints = {k: v for k, v in self._setpoints.items() if k > done}
        self._publishers = {k: v for k, v in self._publishers.items() if k > done}
        self._conditions = _keep_in_force(self._conditions, done)
        self._disturbances = _keep_in_force(self._disturbances, done)
        # A forced step's tick is also the next sample's tick: it is due at once.
        self._due, self._forced = self._forced, False
        self.t_s = None
        return Step(conditions, setpoints, late, timed_out, disturbances, conflicts)

    def describe_missing(self) -> str:
        """Which node did not answer the current sample (for the timeout message)."""
        key = stamp_key(self.t_s)
        conditions = self._conditions.get(key)
        have = self._setpoints.get(key, {})
        missing = [j for j in range(self.n_flows) if j not in have]
        parts = [name for name, table in (('conditions', self._conditions),
                                          ('disturbances', self._disturbances))
                 if key not in table]
        who = [f'supervisor_node ({", ".join(parts)})'] if parts else []
        if missing:
            flows = ', '.join(f'q{j}' for j in missing)
            if conditions is not None and Structure(conditions.structure) is Structure.MPC:
                who.append(f'mpc_node (flow setpoints {flows})')
            else:
                # Station i owns q_i; station 1 also owns q_0.
                tanks = sorted({max(j, 1) for j in missing})
                who.append(', '.join(f'src_node of tank {i}' for i in tanks)
                           + f' (flow setpoints {flows})')
        return (f'lockstep timeout: no answer within {self.timeout_s:g} s for the sample at '
                f't = {self.t_s:g} s from: ' + '; '.join(who))


def _in_force(stamped: Dict[int, object], key: int):
    """The value with the newest stamp at or before ``key`` (None if none)."""
    stamps = [k for k in stamped if k <= key]
    return stamped[max(stamps)] if stamps else None


def _keep_in_force(stamped: Dict[int, object], done: int) -> Dict[int, object]:
    """Drop what a step at ``done`` made obsolete: keep the one in force and newer ones."""
    newest = max((k for k in stamped if k <= done), default=None)
    return {k: v for k, v in stamped.items() if newest is None or k >= newest}
