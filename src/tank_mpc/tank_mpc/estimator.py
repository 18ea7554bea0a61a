r"""What the line MPC does not measure, estimated from what it does (pure numpy, no ROS).

The MPC sees the levels ``y_k`` (possibly noisy) and, through the valve feedback, the flows
``u_{k-1}`` the valves delivered over the last sample. It is not told about leaks, unmeasured
plugs or how wrong its model's tank areas are. Two estimators recover what offset-free
control needs (:class:`OffsetFreeEstimator` runs both each sample; tank_mpc.controller uses
it when ``MpcSettings.offset_free``):

1. Levels and disturbances: a Kalman filter on the disturbance-augmented model
------------------------------------------------------------------------------
Tank i's mass balance with an unmeasured outflow ``d_i`` [kg/min]: a leak is ``d_i > 0``; an
unmeasured inflow, or a model area that is not the plant's, shows up as a ``d_i`` of either
sign. Sampled exactly (flows constant over a sample), with an integrating disturbance:

.. math::

    h_{k+1} = h_k + B_d u_k - G d_k + w_{h,k}, \qquad G = dt\,\mathrm{diag}(1/(\rho A_i)),

    d_{k+1} = d_k + w_{d,k}, \qquad y_k = h_k + v_k,

``A_i`` the model's areas (the controller's, which may differ from the plant's), levels in m,
flows in kg/min, ``dt`` in min; ``w_h ~ N(0, \sigma_h^2 I)``, ``w_d ~ N(0, \sigma_d^2 I)``,
``v ~ N(0, \sigma_y^2 I)`` (MpcSettings ``level_process_noise_m``,
``disturbance_noise_kg_min``, ``level_noise_m``). With ``z = (h, d)``,
``F = [[I, -G], [0, I]]`` and ``C = [I, 0]``, one predict-update per sample:

.. math::

    z^- = F z_{k-1} + [B_d; 0] u_{k-1}, \qquad P^- = F P_{k-1} F^T + W,

    e_k = y_k - C z^-, \quad S = C P^- C^T + V, \quad K = P^- C^T S^{-1},

    z_k = z^- + K e_k, \qquad P_k = (I - KC) P^- (I - KC)^T + K V K^T \ \text{(Joseph form)}.

The filter starts (and restarts after a reset) at ``h = y``, ``d = 0``,
``P = diag(\sigma_y^2 I, \sigma_{d,0}^2 I)`` (``initial_disturbance_std_kg_min``). The level
prediction is computed as the plant integrates, ``h + (u_{i-1} - u_i - d_i) dt / (\rho A_i)``
(tank_plant.model), so on a line the model matches exactly (no leak, no unmeasured plug, the
plant's areas) the innovation is exactly zero, ``d`` stays exactly 0 and the MPC is the
report's, bit for bit: the estimator can always be on.

A reading that is lost (NaN), physically impossible or frozen (the verdict of
tank_plant.level_observer.ReadingMonitor, one per tank) corrects nothing: that tank is
predicted from the flows alone until its reading is taken again (docs/structures.md §8).

*Why a Kalman filter and not moving-horizon estimation:* the model is linear, the noises are
taken as Gaussian and the disturbance has no bound worth imposing (model error acts with
either sign), so the Kalman filter is the minimum-variance estimator, and an unconstrained
MHE with the Kalman arrival cost returns the same estimate at the price of a QP per sample.
MHE pays where there are constraints (``d >= 0`` for a pure leak) or a nonlinear model; the
capacity of a plug, the one constraint that matters here, is estimated directly below.
*Why time-varying:* after a reset (the MPC taking over from another structure) the large
initial disturbance covariance lets the filter learn ``d`` within minutes, after which ``P``
converges to the steady-state (DARE) solution (the pair ``(F, C)`` is observable because
``G`` is nonsingular), so it costs nothing in steady operation; the covariance it carries
is published on the estimate topic.

*Offset-free* (Muske & Badgwell 2002; Pannocchia & Rawlings 2003): there are as many
disturbances as measured levels and ``[[I - I, G], [I, 0]]`` has full rank, so at any
steady state of the closed loop the filter's ``d`` is constant, hence ``K_d e = 0`` with
``K_d`` nonsingular, so ``e = 0`` and ``h^ = y``. The MPC predicts with ``d^`` and steers to
targets that are an equilibrium of that model at ``h = h_s`` (tank_mpc.problem), so its
steady state has ``h^ = h_s``: zero level offset under a constant leak and under model error.

2. Capacities of unmeasured plugs
---------------------------------
A plug the operator has not announced is seen in the valve feedback: "the level controller
tries to open the valve more but nothing happens to the flow" (report, section 3.2). Per flow
``q_j``, with ``s_j`` the setpoint the MPC sent for the last sample and ``a_j`` the flow
delivered (:class:`CapacityEstimate`):

* ``s_j - a_j > tol`` (``capacity_tolerance_kg_min``): the flow's maximum is at most ``a_j``;
  the evidence ``c_j`` becomes ``a_j`` and its age 0. Not for an outflow ``q_j`` (j >= 1)
  whose tank j is at or below ``capacity_dry_level_m``: an empty tank cannot deliver, the
  pipe may be fine;
* the estimate is ``c_j`` for ``capacity_hold_min`` after the evidence, then it rises at
  ``capacity_probe_rate_kg_min2`` (kg/min per minute): the MPC, whose bottleneck flow sits on
  its bound, asks a little more each sample (a probe of a few kg/min), which either is short
  again (new evidence, ``c_j`` confirmed) or is delivered;
* a flow delivered above ``c_j`` by more than ``tol`` (the probe passed, or more) drops the
  estimate: the restriction has gone (a cleared plug), the conditions' maximum holds again.

Probing gently keeps a standing plug from disturbing the line (a probe moves u_s by about
``rate dt`` for one sample) while a cleared plug is found within ``capacity_hold_min`` plus
``tol / (rate dt)`` samples.

The MPC bounds each flow by the smaller of the conditions' maximum (what the operator knows)
and this estimate. A measured plug is in the conditions, so the MPC never asks for more than
the valve passes and the estimate never forms. The comparison assumes the valves applied the
setpoints the MPC sent for the sample (lockstep, and real time when the answer is in time);
a plant that held an older, lower setpoint (fail-last) looks like a plug until the next
probe passes. A sample the MPC did not compute resets it (tank_mpc.protocol), so the
estimator only ever predicts over one sample.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Optional, Sequence

import numpy as np

from tank_plant.level_observer import ReadingMonitor
from tank_plant.model import LineParams

from .problem import discrete_model
from .settings import MpcSettings


@dataclass(frozen=True)
class Estimate:
    """The estimator's state after sample k's measurement (n tanks, n+1 flows)."""

    levels_m: np.ndarray
    """h^: estimated levels [m]."""
    disturbances_kg_min: np.ndarray
    """d^: estimated unmeasured outflow out of each tank [kg/min] (a leak is positive)."""
    level_variance_m2: np.ndarray
    """Diagonal of P for the levels [m^2]."""
    disturbance_variance_kg2_min2: np.ndarray
    """Diagonal of P for the disturbances [(kg/min)^2]."""
    innovation_m: np.ndarray
    """e_k = y_k - h^-: measured minus predicted level [m] (0 at the first sample)."""
    capacities_kg_min: np.ndarray
    """Estimated maximum of each flow [kg/min]; inf where nothing is known."""
    reading_modes: tuple = ()
    """The verdict on each tank's reading (contract.SENSOR_MODES, tank_plant.level_observer)."""


class DisturbanceKalmanFilter:
    """Time-varying Kalman filter on levels and per-tank disturbances (module docstring, 1)."""

    def __init__(self, params: LineParams, dt_min: float, level_noise_m: float,
                 level_process_noise_m: float, disturbance_noise_kg_min: float,
                 initial_disturbance_std_kg_min: float):
        n = params.n_tanks
        self.n = n
        self.dt_min = float(dt_min)
        self._caps = np.asarray(params.capacities_kg_per_m, dtype=float)
        _, bd = discrete_model(params, dt_min)
        g = np.diag(self.dt_min / self._caps)
        self.f = np.block([[np.eye(n), -g], [np.zeros((n, n)), np.eye(n)]])
        self.input_matrix = np.vstack([bd, np.zeros((n, n + 1))])
        self.process_cov = np.diag([level_process_noise_m ** 2] * n
                                   + [disturbance_noise_kg_min ** 2] * n)
        self.measurement_cov = level_noise_m ** 2 * np.eye(n)
        self.initial_cov = np.diag([level_noise_m ** 2] * n
                                   + [initial_disturbance_std_kg_min ** 2] * n)
        # The verdict on each reading (tank_plant.level_observer): a reading a level cannot
        # reach in one sample (q_max dt / (rho A)), or frozen, does not correct the estimate.
        self.heights_m = np.asarray(params.heights_m, dtype=float)
        self.monitors = [ReadingMonitor(top, params.q_max_kg_min * self.dt_min / cap)
                         for top, cap in zip(params.heights_m, self._caps)]
        self.reset()

    def reset(self) -> None:
        """Forget the state: the next update starts from its measurement."""
        self.z: Optional[np.ndarray] = None
        self.p: Optional[np.ndarray] = None
        self.innovation = np.zeros(self.n)

    @property
    def reading_modes(self) -> tuple:
        """The verdict on each tank's last reading (contract.SENSOR_MODES)."""
        return tuple(m.mode for m in self.monitors)

    def predict_levels(self, levels_m: np.ndarray, disturbances_kg_min: np.ndarray,
                       flows_kg_min: np.ndarray) -> np.ndarray:
        """h + (u_{i-1} - u_i - d_i) dt / (rho A_i): one sample of the model, as the plant."""
        u = flows_kg_min
        return levels_m + (u[:-1] - u[1:] - disturbances_kg_min) * self.dt_min / self._caps

    def update(self, measured_levels_m: np.ndarray, applied_flows_kg_min: np.ndarray,
               prior_levels_m: Optional[np.ndarray] = None) -> None:
        """Sample k: predict with the flows delivered over the last sample, correct with y_k.

        A reading that is NaN (lost) or that its monitor rejects corrects nothing: its tank
        is predicted from the flows alone. A filter that starts without a reading starts
        that tank at ``prior_levels_m`` (the setpoint) with the whole range as its spread.
        """
        n = self.n
        y = np.asarray(measured_levels_m, dtype=float)
        if self.z is None:
            lost = np.isnan(y)
            prior = y if prior_levels_m is None else np.asarray(prior_levels_m, dtype=float)
            self.z = np.concatenate([np.where(lost, prior, y), np.zeros(n)])
            self.p = self.initial_cov.copy()
            self.p[:n, :n][lost, lost] = (self.heights_m[lost] / 2.0) ** 2
            for i, monitor in enumerate(self.monitors):
                monitor.judge(y[i], self.z[i], 0.0, float(np.sqrt(self.p[i, i])))
            self.innovation = np.zeros(n)
            return
        h, d = self.z[:n], self.z[n:]
        u = np.asarray(applied_flows_kg_min, dtype=float)
        z_pred = np.concatenate([np.clip(self.predict_levels(h, d, u), 0.0, self.heights_m), d])
        p_pred = self.f @ self.p @ self.f.T + self.process_cov
        e = y - z_pred[:n]
        s = p_pred[:n, :n] + self.measurement_cov
        trusted = np.array([monitor.judge(y[i], z_pred[i], z_pred[i] - h[i],
                                          float(np.sqrt(s[i, i]))).trusted
                            for i, monitor in enumerate(self.monitors)])
        self.innovation = e
        if trusted.all():
            gain = np.linalg.solve(s, p_pred[:n, :]).T   # P^- C^T S^-1 (S, P symmetric)
        else:
            # Correct with the trusted readings only (C's rows of the others left out).
            rows = np.flatnonzero(trusted)
            gain = np.zeros((2 * n, n))
            if rows.size:
                gain[:, rows] = np.linalg.solve(s[np.ix_(rows, rows)], p_pred[rows, :]).T
            e = np.where(trusted, e, 0.0)
        self.z = z_pred + gain @ e
        i_kc = np.eye(2 * n)
        i_kc[:, :n] -= gain
        self.p = i_kc @ p_pred @ i_kc.T + gain @ self.measurement_cov @ gain.T

    def state(self) -> dict:
        """A checkpoint (plain lists; None before the first update)."""
        return {'z': None if self.z is None else self.z.tolist(),
                'p': None if self.p is None else self.p.tolist(),
                'innovation': [None if np.isnan(x) else float(x) for x in self.innovation],
                'monitors': [m.state() for m in self.monitors]}

    def restore(self, state: dict) -> None:
        z, p = state['z'], state['p']
        if z is not None and (len(z) != 2 * self.n or np.shape(p) != (2 * self.n, 2 * self.n)):
            raise ValueError(f'a saved estimator of another line (not {self.n} tanks)')
        self.z = None if z is None else np.array(z, dtype=float)
        self.p = None if p is None else np.array(p, dtype=float)
        self.innovation = np.array([np.nan if x is None else x for x in state['innovation']],
                                   dtype=float)
        for monitor, saved in zip(self.monitors, state.get('monitors') or []):
            monitor.restore(saved)


class CapacityEstimate:
    """Maxima of flows delivered below their setpoints (module docstring, 2) [kg/min]."""

    def __init__(self, n_tanks: int, dt_min: float, tolerance_kg_min: float,
                 hold_min: float, probe_rate_kg_min2: float, dry_level_m: float):
        self.n_flows = n_tanks + 1
        self.dt_min = float(dt_min)
        self.tolerance = float(tolerance_kg_min)
        self.hold_samples = max(1, int(math.ceil(hold_min / dt_min - 1e-9)))
        self.probe_step = float(probe_rate_kg_min2) * self.dt_min
        self.dry_level_m = float(dry_level_m)
        self.reset()

    def reset(self) -> None:
        """Forget every estimate."""
        #: c_j: the last flow delivered short of its setpoint (inf: no evidence).
        self.evidence = np.full(self.n_flows, np.inf)
        #: Samples since each evidence.
        self.ages = np.zeros(self.n_flows, dtype=int)

    @property
    def capacities(self) -> np.ndarray:
        """The estimated maxima: c_j, rising by ``probe_step`` per sample after the hold."""
        probing = np.maximum(self.ages - self.hold_samples, 0)
        return self.evidence + self.probe_step * probing

    def update(self, asked_kg_min: Optional[np.ndarray], applied_kg_min: np.ndarray,
               levels_m: np.ndarray) -> np.ndarray:
        """Sample k: compare the setpoints of the last sample with what was delivered.

        ``asked_kg_min`` None (nothing was asked yet) reveals nothing. Returns the estimates.
        """
        if asked_kg_min is None:
            return self.capacities
        applied = np.asarray(applied_kg_min, dtype=float)
        short = np.asarray(asked_kg_min, dtype=float) - applied > self.tolerance
        # An outflow q_j (j >= 1) from an empty tank j is short for want of liquid.
        short[1:] &= np.asarray(levels_m, dtype=float) > self.dry_level_m
        known = np.isfinite(self.evidence) & ~short
        self.ages[known] += 1
        passed = known & (applied > self.evidence + self.tolerance)
        self.evidence[passed] = np.inf
        self.ages[passed] = 0
        self.evidence[short] = applied[short]
        self.ages[short] = 0
        return self.capacities

    def state(self) -> dict:
        return {'evidence_kg_min': [None if math.isinf(c) else float(c)
                                    for c in self.evidence],
                'ages': [int(a) for a in self.ages]}

    def restore(self, state: dict) -> None:
        evidence = state['evidence_kg_min']
        if len(evidence) != self.n_flows:
            raise ValueError(f'a saved capacity estimate of another line (not {self.n_flows} '
                             f'flows)')
        self.evidence = np.array([np.inf if c is None else float(c) for c in evidence])
        self.ages = np.array(state['ages'], dtype=int)


class OffsetFreeEstimator:
    """Kalman filter and capacity estimate of the line, updated once per sample."""

    def __init__(self, params: LineParams, settings: MpcSettings):
        self.filter = DisturbanceKalmanFilter(
            params, settings.dt_min, settings.level_noise_m, settings.level_process_noise_m,
            settings.disturbance_noise_kg_min, settings.initial_disturbance_std_kg_min)
        self.capacity = CapacityEstimate(params.n_tanks, settings.dt_min,
                                         settings.capacity_tolerance_kg_min,
                                         settings.capacity_hold_min,
                                         settings.capacity_probe_rate_kg_min2,
                                         settings.capacity_dry_level_m)

    def reset(self) -> None:
        self.filter.reset()
        self.capacity.reset()

    def update(self, measured_levels_m: Sequence[float], applied_flows_kg_min: Sequence[float],
               asked_kg_min: Optional[Sequence[float]],
               prior_levels_m: Optional[Sequence[float]] = None) -> Estimate:
        """Sample k: ``measured_levels_m`` y_k (NaN: lost), ``applied_flows_kg_min``
        delivered over the last sample, ``asked_kg_min`` the setpoints sent for it (None:
        none of ours), ``prior_levels_m`` where a tank without a reading starts."""
        kf = self.filter
        applied = np.asarray(applied_flows_kg_min, dtype=float)
        kf.update(measured_levels_m, applied, prior_levels_m)
        n = kf.n
        levels = kf.z[:n].copy()
        caps = self.capacity.update(None if asked_kg_min is None else np.asarray(asked_kg_min),
                                    applied, levels)
        variance = np.diag(kf.p)
        return Estimate(levels_m=levels, disturbances_kg_min=kf.z[n:].copy(),
                        level_variance_m2=variance[:n].copy(),
                        disturbance_variance_kg2_min2=variance[n:].copy(),
                        innovation_m=kf.innovation.copy(), capacities_kg_min=caps.copy(),
                        reading_modes=kf.reading_modes)

    def state(self) -> dict:
        return {'filter': self.filter.state(), 'capacity': self.capacity.state()}

    def restore(self, state: dict) -> None:
        self.filter.restore(state['filter'])
        self.capacity.restore(state['capacity'])
