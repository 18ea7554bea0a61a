"""The QP split into HPIPM's stages once, and solved by HPIPM directly (tank_mpc.hpipm):
the default ``hpipm`` path of tank_mpc.qp (its module docstring, "Who solves it")."""
from __future__ import annotations

from typing import Dict, Optional

import casadi as ca
import numpy as np

from .hpipm import OcpDims, OcpQpSolver
from .ocp_layout import OcpLayout


#: What HPIPM is given for the infinite side of a bound whose other side is finite (as CasADi's
#: interface gives it): a bound the scaled variables (of order 1) never come near.
INFINITE_BOUND = 1e8
#: HPIPM minimises ``0.5 w^T H' w + g'^T w``; it is given ``H' = 0.5 H``, ``g' = 0.5 g`` of the
#: objective above, as CasADi's interface gives them, so that its tolerances (on the mean
#: complementarity, in the objective's scale) mean what they meant there; its multipliers are
#: divided by the factor on the way back.
HPIPM_OBJECTIVE_FACTOR = 0.5


class StagedQp:
    """A QP in the OCP layout (``w = [x_0 v_0 x_1 v_1 ... x_N]``, rows ``[gap_0 con_0 ...]``)
    split into HPIPM's stages once, and solved by HPIPM directly (tank_mpc.hpipm).

    ``H`` (block diagonal over the stages) gives each stage's ``Q, S, R``; ``A`` each gap
    row block's ``A_k, B_k`` next to ``-I`` on ``x_{k+1}``, and each constraint row block's
    ``C_k, D_k``. Per sample, the constraint constants become ``b_k = -lba`` of the gap rows
    (there ``lba = uba``), ``g`` the stage gradients, and ``lbx, ubx, lba, uba`` the bounds.
    Every variable is bounded, an infinite bound becoming :data:`INFINITE_BOUND`, as CasADi's
    interface poses it (module docstring), so that both paths solve the same problem.

    :raises ValueError: when H or A do not have the OCP structure of ``layout``.
    """

    def __init__(self, layout: OcpLayout, hess: ca.DM, amat: ca.DM, options: Dict):
        nx, nu, ng = (np.asarray(a) for a in (layout.nx, layout.nu, layout.ng))
        big_n = len(nx) - 1
        stages = np.arange(big_n + 1)
        # Each variable's stage, position within it, and whether it is a state of it.
        stage_start = np.concatenate([[0], np.cumsum(nx + nu)])
        var_stage = np.repeat(stages, nx + nu)
        var_local = np.arange(layout.n_variables) - stage_start[var_stage]
        var_state = var_local < nx[var_stage]
        var_local = np.where(var_state, var_local, var_local - nx[var_stage])
        # Each row's stage, position within its block, and whether it is a gap row.
        nx_next = np.append(nx[1:], 0)
        row_start = np.concatenate([[0], np.cumsum(nx_next + ng)])
        row_stage = np.repeat(stages, nx_next + ng)
        row_local = np.arange(layout.n_constraints) - row_start[row_stage]
        row_gap = row_local < nx_next[row_stage]
        row_local = np.where(row_gap, row_local, row_local - nx_next[row_stage])

        idxbx = tuple(tuple(range(n)) for n in nx)      # every variable bounded (see above)
        idxbu = tuple(tuple(range(n)) for n in nu)
        self.solver = OcpQpSolver(OcpDims(tuple(int(v) for v in nx), tuple(int(v) for v in nu),
                                          tuple(int(v) for v in ng), idxbx, idxbu), options)
        factor = HPIPM_OBJECTIVE_FACTOR

        rows, cols = (np.asarray(a, dtype=int) for a in hess.sparsity().get_triplet())
        values = factor * np.asarray(hess.nonzeros())
        k = var_stage[rows]
        if np.any(k != var_stage[cols]):
            raise ValueError('H couples variables of different stages')
        state_r, state_c = var_state[rows], var_state[cols]
        # S is the (control, state) block; the (state, control) entries are its transpose.
        for name, part in (('Q', state_r & state_c), ('R', ~state_r & ~state_c),
                           ('S', ~state_r & state_c)):
            self.solver.set_entries(name, k[part], var_local[rows[part]],
                                    var_local[cols[part]], values[part])

        rows, cols = (np.asarray(a, dtype=int) for a in amat.sparsity().get_triplet())
        values = np.asarray(amat.nonzeros())
        k, kc = row_stage[rows], var_stage[cols]
        identity = row_gap[rows] & (kc == k + 1)
        if not np.all(var_state[cols[identity]] & (var_local[cols[identity]]
                                                   == row_local[rows[identity]])
                      & (values[identity] == -1.0)):
            raise ValueError('a gap row is not x_(k+1) = A_k x_k + B_k u_k + b_k')
        if np.any(kc[~identity] != k[~identity]):
            raise ValueError('a constraint row reaches into another stage')
        gap, state = row_gap[rows], var_state[cols]
        for name, part in (('A', gap & state), ('B', gap & ~state), ('C', ~gap & state),
                           ('D', ~gap & ~state)):
            part &= ~identity
            self.solver.set_entries(name, k[part], row_local[rows[part]],
                                    var_local[cols[part]], values[part])

        # Where the per-sample vectors come from, in the order of HPIPM's stage fields.
        self._x_at = np.flatnonzero(var_state)
        self._u_at = np.flatnonzero(~var_state)
        self._gap_rows = np.flatnonzero(row_gap)
        self._con_rows = np.flatnonzero(~row_gap)
        # HPIPM's bound multipliers come per stage as [u bounds, x bounds].
        nbx = np.array([len(b) for b in idxbx], dtype=int)
        nbu = np.array([len(b) for b in idxbu], dtype=int)
        lam_start = np.concatenate([[0], np.cumsum(nbx + nbu)])
        self._lam_bu = np.concatenate([lam_start[k] + np.arange(nbu[k]) for k in stages])
        self._lam_bx = np.concatenate([lam_start[k] + nbu[k] + np.arange(nbx[k])
                                       for k in stages])
        self._factor = factor
        self.n_variables = layout.n_variables
        s = self.solver
        self._views = {name: s.vector(name) for name in (
            'q', 'r', 'b', 'lbx', 'ubx', 'lbu', 'ubu', 'lg', 'ug', 'x', 'u', 'lam_lb', 'lam_ub')}

    def solve(self, g, lbx, ubx, lba, uba, x0: Optional[np.ndarray] = None):
        """``(status, iterations, w, lam_w)`` of the QP with this sample's vectors; ``x0`` an
        initial guess (read by HPIPM only with its ``warm_start`` option)."""
        v, factor, big = self._views, self._factor, INFINITE_BOUND
        np.multiply(g[self._x_at], factor, out=v['q'])
        np.multiply(g[self._u_at], factor, out=v['r'])
        np.negative(lba[self._gap_rows], out=v['b'])
        np.maximum(lbx[self._x_at], -big, out=v['lbx'])
        np.minimum(ubx[self._x_at], big, out=v['ubx'])
        np.maximum(lbx[self._u_at], -big, out=v['lbu'])
        np.minimum(ubx[self._u_at], big, out=v['ubu'])
        np.maximum(lba[self._con_rows], -big, out=v['lg'])
        np.minimum(uba[self._con_rows], big, out=v['ug'])
        if x0 is not None:
            v['x'][:] = x0[self._x_at]
            v['u'][:] = x0[self._u_at]
        status, iterations = self.solver.solve(guess=x0 is not None)
        w = np.empty(self.n_variables)
        w[self._x_at] = v['x']
        w[self._u_at] = v['u']
        lam = (v['lam_ub'] - v['lam_lb']) / factor
        lam_w = np.zeros(self.n_variables)
        lam_w[self._x_at] = lam[self._lam_bx]
        lam_w[self._u_at] = lam[self._lam_bu]
        return status, iterations, w, lam_w
