"""Where the QP's variables and constraints sit: the OCP layout of tank_mpc.qp (its
module docstring, "OCP layout"), the layout of CasADi's hpipm interface too."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Tuple

import numpy as np


@dataclass(frozen=True)
class OcpLayout:
    """Positions of the line's quantities in one QP in CasADi's hpipm OCP layout.

    Index arrays have one row per interval ``k`` (``k = 0..N-1``) and hold positions in the
    variable vector (``h``, ``p``, ``u``, ``s``) or in the constraint vector (``*_rows``).
    """

    nx: Tuple[int, ...]
    """States per stage 0..N."""
    nu: Tuple[int, ...]
    """Controls per stage 0..N."""
    ng: Tuple[int, ...]
    """General constraints per stage 0..N."""
    h: np.ndarray
    """N x n: ``h_{k+1}``, the levels at the end of interval k."""
    p: np.ndarray
    """(N-1) x m: ``p_{k+1} = u_k`` (k = 0..N-2), the state copy of the flows."""
    u: np.ndarray
    """N x m: ``u_k``, the flows over interval k."""
    s: np.ndarray
    """N x ns: ``s_{k+1}``, the slacks of the levels at the end of interval k (ns = 0 or n)."""
    level_rows: np.ndarray
    """N x n: rows of ``h_{k+1} = h_k + dt B u_k``."""
    move_rows: np.ndarray
    """(N-1) x m: rows of ``p_{k+1} = u_k``."""
    soft_rows: np.ndarray
    """N x ns: rows of ``h_{k+1} + s_{k+1} >= 0``; the rows ``+ ns`` hold
    ``h_{k+1} - s_{k+1} <= h_max``."""

    @property
    def n_variables(self) -> int:
        return sum(self.nx) + sum(self.nu)

    @property
    def n_constraints(self) -> int:
        return sum(self.nx[1:]) + sum(self.ng)


def ocp_layout(n_tanks: int, n_flows: int, horizon_steps: int, n_slacks: int) -> OcpLayout:
    """The stage dimensions and index maps of the module docstring's OCP layout."""
    n, m, big_n, ns = n_tanks, n_flows, horizon_steps, n_slacks
    nx = [0] + [n + m] * (big_n - 1) + [n]
    nu = [m + ns] * big_n + [0]
    ng = [2 * ns] * big_n + [0]
    stage_start = np.concatenate([[0], np.cumsum(np.add(nx, nu))])   # [x_k v_k] of stage k
    control_start = stage_start[:-1] + nx                            # v_k
    row_start = np.concatenate([[0], np.cumsum(np.add(nx[1:], ng[:-1]))])  # [gap_k con_k]
    k = np.arange(big_n)
    return OcpLayout(
        nx=tuple(nx), nu=tuple(nu), ng=tuple(ng),
        h=stage_start[k + 1, None] + np.arange(n),
        p=stage_start[k[1:], None] + n + np.arange(m),
        u=control_start[k, None] + np.arange(m),
        s=control_start[k, None] + m + np.arange(ns),
        level_rows=row_start[k, None] + np.arange(n),
        move_rows=row_start[k[:-1], None] + n + np.arange(m),
        soft_rows=row_start[k, None] + np.asarray(nx[1:])[:, None] + np.arange(ns))


def _data_slices(n: int, m: int, disturbance: bool = False) -> Dict[str, slice]:
    """Where each field of ProblemData sits in the data vector of the QP's functions.

    With ``disturbance`` the vector ends with ``d`` (n values), else ``d = 0`` is built in.
    """
    sizes = (('levels_m', n), ('prev_flows_kg_min', m), ('flow_upper_kg_min', m),
             ('flow_setpoint_kg_min', 1), ('level_setpoints_m', n))
    if disturbance:
        sizes += (('disturbance_kg_min', n),)
    ends = np.cumsum([size for _, size in sizes])
    return {name: slice(int(end - size), int(end)) for (name, size), end in zip(sizes, ends)}
