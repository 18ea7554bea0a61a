r"""The MPC problem both formulations solve, its data per sample, and a plan.

One sample's problem (report section 3.5, eq. 32-38), with flows ``u_k = q_{0..N},k``
constant over interval ``k = 0..N-1`` (length ``dt``) and ``h_{k+1}`` the levels at its end:

.. math::

    \min \sum_{k=0}^{N-1} (h_{k+1} - h_s)^T Q (h_{k+1} - h_s)
        + (u_k - u_s)^T W (u_k - u_s) + \Delta u_k^T R \Delta u_k
        + \sum_i \rho_1 s_{i,k+1} + \rho_2 s_{i,k+1}^2

subject to the model ``dh/dt = B u`` from :class:`tank_plant.model.LineParams` (collocated
in tank_mpc.formulation, exact in tank_mpc.qp), ``h_0`` = the measured (or estimated) levels,
``\Delta u_0 = u_0 - u_{prev}`` (the flows applied in the previous sample),
``\Delta u_k = u_k - u_{k-1}``, ``0 <= u_k <= u_max`` (each flow's maximum, plugs
included) and, with soft level bounds, ``-s <= h <= height + s``, ``s >= 0``.

The flow setpoint ``u_s`` is one number: the lowest of the flows' setpoints, i.e. the TPM
setpoint and the (manual) maxima of the flows (report: "the lowest of the individual flow's
setpoints"). With a plug in pipe ``i`` it is the plug's maximum, so the optimum at steady
state runs every flow at the bottleneck's capacity.

Bounds on the TPM ``q_0``: only its maximum, not its setpoint. The TPM setpoint enters the
problem through ``u_s`` alone, as in the report (eq. 34, flows bounded 0..9000). Checked
against the independent reference (tests/test_mpc_closed_loop.py): on the q1 and q3 plugs the
optimal q_0 never exceeds the TPM setpoint (it only falls after a plug, first move 4402.4 kg/min
on the q3 plug), so the bound ``q_0 <= TPM setpoint`` would be inactive and the reference
numbers hold either way, mathematically. Numerically they do not: with that bound, q_0 sits on
it at the nominal operating point, an interior-point solver keeps it a little inside
(hpipm: 0.1 kg/min below 4500 for all flows before the plug) and the first move at the plug
becomes 4402.39 / 4401.44 / 4397.17, off the reference's 4401.5 and 4397.3 at their printed
precision. And the soft TPM setpoint lets the MPC refill a line that is below its level
setpoints with a brief q_0 above the setpoint, which the report's formulation allows.

Unmeasured disturbances (offset-free MPC, tank_mpc.estimator)
--------------------------------------------------------------
With an estimated unmeasured outflow ``d_i`` [kg/min] out of each tank (a leak is
``d_i > 0``; model error shows up as a ``d`` of either sign), tank i's balance is
``dh_i/dt = (q_{i-1} - q_i - d_i) / (rho A_i)``. With the cumulative disturbance
``D_j = d_1 + ... + d_j`` (``D_0 = 0``, :func:`disturbance_flow_offset`) this is
``dh/dt = B (u + D)`` exactly (``(B D)_i = (D_{i-1} - D_i) / (rho A_i) = -d_i / (rho A_i)``),
so both formulations predict with ``u + D`` in place of ``u``. The steady states of that model
are ``q_j = T - D_j`` for one throughput ``T`` (what enters at the inlet, minus what left
upstream of pipe j), so the flow targets of the W term are ``u_{s,j} = u_s - D_j``
(``ProblemData.flow_targets_kg_min``) with ``u_s = T = min(TPM setpoint, min_j(q_j^max + D_j))``
(:func:`flow_setpoint`): the largest throughput whose targets respect every maximum. The
targets are then an equilibrium of the prediction model with ``h = h_s``, so a constant
disturbance leaves no steady-state level offset (the cost's minimum is a steady state of the
model at the setpoints). With ``d = 0`` everything above is the report's problem, to the bit
(``D = 0`` is added and subtracted exactly).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from tank_plant.model import LineParams

from .settings import MpcSettings


@dataclass(frozen=True)
class ProblemData:
    """The numbers that change from sample to sample (units m and kg/min)."""

    levels_m: np.ndarray
    """h_0: measured levels, one per tank."""
    prev_flows_kg_min: np.ndarray
    """u_prev: the flows applied in the previous sample (reference of Delta u_0)."""
    flow_upper_kg_min: np.ndarray
    """Upper bound of each flow over the whole horizon (its maximum)."""
    flow_setpoint_kg_min: float
    """u_s: the lowest of the flows' setpoints."""
    level_setpoints_m: np.ndarray
    """h_s: one per tank."""
    disturbance_kg_min: Optional[np.ndarray] = None
    """d: estimated unmeasured outflow out of each tank [kg/min] (None: zero, the report's
    problem)."""

    @property
    def flow_offset_kg_min(self) -> np.ndarray:
        """D: the disturbance as a flow offset, ``D_j = d_1 + ... + d_j`` (module docstring)."""
        return disturbance_flow_offset(self.disturbance_kg_min, len(self.prev_flows_kg_min))

    @property
    def flow_targets_kg_min(self) -> np.ndarray:
        """u_{s,j} = u_s - D_j: the flows of the steady state at throughput u_s [kg/min]."""
        return self.flow_setpoint_kg_min - self.flow_offset_kg_min


@dataclass
class Plan:
    """A solver's answer: the planned flows and levels over the horizon and its status."""

    success: bool
    status: str
    iterations: int
    cost: float
    flows_kg_min: np.ndarray
    """N x (n+1): u_0..u_{N-1}; row 0 is the move to apply now."""
    levels_m: np.ndarray
    """(N+1) x n: h_0..h_N predicted at the ends of the intervals."""
    slacks_m: Optional[np.ndarray] = None
    """N x n level-bound violations s_1..s_N (None without soft bounds)."""


def disturbance_offset_matrix(n_tanks: int) -> np.ndarray:
    """S ((N+1) x N), ``S[j, i] = 1`` for ``i < j``: ``D = S d`` (module docstring)."""
    return np.tril(np.ones((n_tanks + 1, n_tanks)), -1)


def disturbance_flow_offset(disturbance_kg_min, n_flows: int) -> np.ndarray:
    """D_j = d_1 + ... + d_j for j = 0..N (D_0 = 0) [kg/min]; zeros for ``None``."""
    if disturbance_kg_min is None:
        return np.zeros(n_flows)
    return disturbance_offset_matrix(n_flows - 1) @ np.asarray(disturbance_kg_min, dtype=float)


def flow_setpoint(flow_maxima_kg_min, tpm_setpoint_kg_min: float,
                  disturbance_kg_min=None) -> float:
    """u_s: the lowest of the TPM setpoint and the flows' maxima [kg/min].

    With a disturbance ``d`` (module docstring): ``min(TPM setpoint, min_j(q_j^max + D_j))``,
    the largest throughput whose steady-state flows ``u_s - D_j`` respect every maximum.
    """
    maxima = np.asarray(flow_maxima_kg_min, dtype=float)
    maxima = maxima + disturbance_flow_offset(disturbance_kg_min, maxima.size)
    return float(min(float(tpm_setpoint_kg_min), float(np.min(maxima))))


def discrete_model(params: LineParams, dt_min: float) -> Tuple[np.ndarray, np.ndarray]:
    """Exact sampled model ``h_{k+1} = A h_k + Bd u_k`` of ``dh/dt = B u``, u constant.

    ``A = I`` and ``Bd = dt B`` exactly (``exp([[0, B], [0, 0]] dt)`` truncates after the
    linear term because the augmented matrix is nilpotent).
    """
    b = np.asarray(params.flow_to_level_rate(), dtype=float)
    return np.eye(params.n_tanks), dt_min * b


def plan_cost(settings: MpcSettings, params: LineParams, data: ProblemData,
              flows_kg_min: np.ndarray, levels_m: np.ndarray,
              slacks_m: Optional[np.ndarray] = None,
              weights: Optional[Tuple[np.ndarray, np.ndarray, np.ndarray]] = None) -> float:
    """Objective value of a plan (the formula in this module's docstring), in its own units.

    Used to report one comparable cost whatever the (scaled) formulation solved.
    ``weights`` are ``settings.weights(n)`` if the caller has them already.
    """
    q_w, w_w, r_w = weights if weights is not None else settings.weights(params.n_tanks)
    u = np.asarray(flows_kg_min, dtype=float)
    h = np.asarray(levels_m, dtype=float)[1:]
    du = np.diff(np.vstack([data.prev_flows_kg_min, u]), axis=0)
    cost = (np.sum(q_w * (h - data.level_setpoints_m) ** 2)
            + np.sum(w_w * (u - data.flow_targets_kg_min) ** 2)
            + np.sum(r_w * du ** 2))
    if slacks_m is not None:
        # Clipped at 0: IPOPT relaxes bounds by ~1e-8, which is no violation to pay for.
        s = np.maximum(np.asarray(slacks_m, dtype=float), 0.0)
        cost += (settings.level_slack_linear_weight * np.sum(s)
                 + settings.level_slack_quadratic_weight * np.sum(s ** 2))
    return float(cost)


def shift(array: np.ndarray, steps: int = 1) -> np.ndarray:
    """Shift a plan by ``steps`` samples along axis 0, repeating the last row at the end."""
    a = np.asarray(array)
    if steps <= 0:
        return a.copy()
    if steps >= a.shape[0]:
        return np.repeat(a[-1:], a.shape[0], axis=0)
    return np.concatenate([a[steps:], np.repeat(a[-1:], steps, axis=0)], axis=0)


class WarmStartMemory:
    """The warm start a formulation keeps between samples (``_guess``), for both formulations.

    A tuple of arrays (a formulation's previous plan, shifted) or None (cold start);
    :attr:`warm_start` reads and restores it, as a checkpoint does.
    """

    _guess: Optional[Tuple[Optional[np.ndarray], ...]] = None

    def reset(self) -> None:
        """Forget the warm start."""
        self._guess = None

    @property
    def warm_start(self):
        """The warm start for the next sample (arrays, None: cold), for a checkpoint."""
        return self._guess

    @warm_start.setter
    def warm_start(self, arrays) -> None:
        self._guess = None if arrays is None else tuple(
            None if a is None else np.asarray(a, dtype=float) for a in arrays)
