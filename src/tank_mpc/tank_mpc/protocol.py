"""What the MPC computes at a sample, from what it has received (pure, no rclpy).

The MPC node and the in-process closed loop (tank_sim.closed_loop) feed an
:class:`MpcProtocol` the levels, applied flows and conditions of each sample; ``poll()``
returns ``None`` (wait), :class:`~tank_msgs_py.sync.Idle` (an SRC structure is
active: only listen) or an :class:`MpcReply`. The MPC answers the newest complete sample; a
plan made before another structure ran is stale, so the first MPC sample after one that the
MPC did not compute starts from a reset controller (no warm start from an old plan).
A LineMpc whose settings ask for it (``offset_free``, the default) runs behind the
estimator of tank_mpc.offset_free: the levels and applied flows fed here are what it
estimates from.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from tank_msgs_py.codec import stamp_key
from tank_msgs_py.contract import Structure
from tank_msgs_py.sync import APPLIED, Idle, LEVELS, LineInputs

from tank_mpc.controller import LineMpc, MpcResult
from tank_mpc.offset_free import offset_free


@dataclass(frozen=True)
class MpcReply:
    """The MPC's answer to sample ``t_s``: setpoints of q_0..q_N and the solver's result."""

    t_s: float
    result: MpcResult
    #: The controller was reset before this sample (first MPC sample after another structure).
    reset: bool


class MpcProtocol(LineInputs):
    """The line MPC (LineMpc) behind the per-sample rules above."""

    def __init__(self, mpc: LineMpc, dt_s: float, conditions_timeout_s: float = 0.0):
        super().__init__(conditions_timeout_s)
        self.mpc = offset_free(mpc)
        self.dt_s = dt_s
        self._last_computed: Optional[int] = None

    def state(self, reply: Optional[MpcReply] = None) -> dict:
        """A checkpoint: the controller's state, the last sample computed and its setpoints."""
        return {'last_computed_key': self._last_computed, 'mpc': self.mpc.state(),
                'reply': None if reply is None else {
                    't_s': reply.t_s, 'flows_kg_min': list(reply.result.flows_kg_min)}}

    def restore(self, state: dict):
        """Continue from :meth:`state` (at the next sample warm, later from a reset MPC).

        Returns (t_s, flows) of the last reply, which counts as answered and is to be sent
        again: it may have been lost with the old process; a second copy changes nothing.
        """
        self.mpc.restore(state['mpc'])
        self._last_computed = state['last_computed_key']
        reply = state.get('reply')
        if reply is None:
            return None
        self.inbox.answered(reply['t_s'])
        return reply['t_s'], list(reply['flows_kg_min'])

    def poll(self, now_s: float = 0.0):
        """What to do at wall time ``now_s`` [s] (only matters with a conditions timeout)."""
        sample = self.line_sample(now_s)
        if sample is None:
            return None
        t_s, c, _substituted = sample
        self.inbox.answered(t_s)
        if Structure(c.structure) is not Structure.MPC:
            return Idle(t_s)
        reset = self._last_computed != stamp_key(t_s - self.dt_s)
        if reset:
            self.mpc.reset()
        result = self.mpc.step(self.inbox.get(LEVELS, t_s), self.inbox.get(APPLIED, t_s),
                               c.flow_maxima, c.tpm_setpoint, c.level_setpoints)
        self._last_computed = stamp_key(t_s)
        return MpcReply(t_s, result, reset)
