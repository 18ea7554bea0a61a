"""The offset-free line MPC: the estimator of tank_mpc.estimator in front of LineMpc (pure).

Each sample, :meth:`OffsetFreeMpc.step` takes what the MPC node receives — the measured
levels, the flows delivered over the last sample (valve feedback) and the conditions — and

1. updates the estimator with the measured levels, the delivered flows and the setpoints it
   sent for the last sample (:class:`~tank_mpc.estimator.OffsetFreeEstimator`);
2. solves :class:`~tank_mpc.controller.LineMpc` from the estimated levels, with the estimated
   disturbances in the prediction and in the flow targets (tank_mpc.problem), and each flow
   bounded by the smaller of its maximum in the conditions and its estimated capacity;
3. returns LineMpc's result, which carries the estimate (``MpcResult.estimate``).

LineMpc stays what it was (one solve per sample, warm start, status check, the failure policy
and its fallback); a fallback move is clipped to the estimated bounds too. A reset (the first
MPC sample after another structure ran) restarts the estimator from the next measurement.

The estimator is always on (``MpcSettings.offset_free``, default True, is how the MpcProtocol
wraps a LineMpc: :func:`offset_free`): a controller cannot know that a disturbance is
unmeasured, which is the point, and on a line that its model matches exactly (a measured plug,
no leak, the plant's areas) the estimate is the measurement bit for bit, so the MPC is the
report's and reproduces its figures (tank_mpc.estimator).
"""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from .controller import LineMpc, MpcResult
from .estimator import OffsetFreeEstimator


class OffsetFreeMpc:
    """LineMpc behind the disturbance and capacity estimator; the interface of LineMpc."""

    def __init__(self, mpc: LineMpc):
        self.mpc = mpc
        self.params = mpc.params
        self.settings = mpc.settings
        self.estimator = OffsetFreeEstimator(mpc.params, mpc.settings)
        self.reset()

    @property
    def formulation(self):
        return self.mpc.formulation

    @property
    def failed(self) -> bool:
        return self.mpc.failed

    @property
    def consecutive_failures(self) -> int:
        return self.mpc.consecutive_failures

    @property
    def last_result(self) -> Optional[MpcResult]:
        return self.mpc.last_result

    def reset(self) -> None:
        """Reset the MPC (warm start, plan, failure count) and the estimator."""
        self.mpc.reset()
        self.estimator.reset()
        #: The setpoints sent for the current sample (the capacity estimate compares them
        #: with what the valves deliver).
        self._asked: Optional[np.ndarray] = None

    def state(self) -> dict:
        """A checkpoint: LineMpc's, the estimator's and the setpoints last sent (JSON)."""
        return dict(self.mpc.state(), estimator=self.estimator.state(),
                    asked=None if self._asked is None else self._asked.tolist())

    def restore(self, state: dict) -> None:
        """Continue from :meth:`state` (a checkpoint without an estimator: from a reset one)."""
        self.mpc.restore(state)
        if state.get('estimator') is None:
            self.estimator.reset()
        else:
            self.estimator.restore(state['estimator'])
        asked = state.get('asked')
        self._asked = None if asked is None else np.array(asked, dtype=float)

    def step(self, levels_m: Sequence[float], prev_flows_kg_min: Sequence[float],
             flow_maxima_kg_min: Sequence[float], tpm_setpoint_kg_min: float,
             level_setpoints_m: Sequence[float]) -> MpcResult:
        """One sample (arguments as :meth:`LineMpc.step`, ``levels_m`` measured).

        Raises ValueError on bad inputs before anything is updated.
        """
        readings = np.asarray(levels_m, dtype=float)
        # A lost reading (NaN) is the estimator's to handle; the rest is checked as before.
        measured = self.mpc.problem_data(
            np.where(np.isnan(readings), np.asarray(level_setpoints_m, dtype=float), readings),
            prev_flows_kg_min, flow_maxima_kg_min, tpm_setpoint_kg_min, level_setpoints_m)
        estimate = self.estimator.update(readings, measured.prev_flows_kg_min, self._asked,
                                         measured.level_setpoints_m)
        bounds = np.minimum(measured.flow_upper_kg_min, estimate.capacities_kg_min)
        result = self.mpc.step(estimate.levels_m, measured.prev_flows_kg_min, bounds,
                               tpm_setpoint_kg_min, measured.level_setpoints_m,
                               disturbance_kg_min=estimate.disturbances_kg_min)
        result.estimate = estimate
        self._asked = np.array(result.flows_kg_min)
        return result


def offset_free(mpc):
    """``mpc`` with the estimator in front if its settings ask for it (and it has none yet).

    Anything else (a LineMpc with ``offset_free=False``, an OffsetFreeMpc) is returned as is.
    """
    if isinstance(mpc, LineMpc) and mpc.settings.offset_free:
        return OffsetFreeMpc(mpc)
    return mpc
