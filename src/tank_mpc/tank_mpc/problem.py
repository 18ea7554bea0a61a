r"""The MPC problem both formulations solve, its data per sample, and a plan.

One sample's problem (report section 3.5, eq. 32-38), with flows ``u_k = q_{0..N},k``
constant over interval ``k = 0..N-1`` (length ``dt``) and ``h_{k+1}`` the levels at its end:

.. math::

    \min \sum_{k=0}^{N-1} (h_{k+1} - h_s)^T Q (h_{k+1} - h_s)
        + (u_k - u_s)^T W (u_k - u_s) + \Delta u_k^T R \Delta u_k
        + \sum_i \rho_1 s_{i,k+1} + \rho_2 s_{i,k+1}^2

subject to the model ``dh/dt = B u`` from :class:`tank_plant.model.LineParams` (collocated
in tank_mpc.formulation, exact in tank_mpc.qp), ``h_0`` = the measured levels,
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


def flow_setpoint(flow_maxima_kg_min, tpm_setpoint_kg_min: float) -> float:
    """u_s: the lowest of the TPM setpoint and the flows' maxima [kg/min]."""
    return float(min(float(tpm_setpoint_kg_min), float(np.min(flow_maxima_kg_min))))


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
            + np.sum(w_w * (u - data.flow_setpoint_kg_min) ** 2)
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
