r"""The report's MPC as a structured QP, solved with a Riccati-based interior-point solver.

Why this is the same problem as tank_mpc.formulation
----------------------------------------------------
The model ``dh/dt = B u`` (report eq. 23) is linear and the flows are constant over each
10 s interval, so on an element the level's derivative is constant and the level is linear
in time. Radau collocation with ``K`` points represents polynomials of degree ``K`` exactly,
so its states are the exact solution: ``h_{k,c} = h_k + t_c dt B u_k`` (each row of the
collocation matrix M sums to ``t_c``), and in particular ``h_{k+1} = h_k + dt B u_k``. The
collocation points inside an element carry no cost and no constraint (cost and level bounds
act on the element ends, see tank_mpc.problem), so eliminating them leaves exactly this
discrete model with the same quadratic cost and linear bounds: a convex QP with the same
minimiser. The tests check it: the closed loops of both agree to 1e-3 m and 1 kg/min.

OCP structure
-------------
Stage ``k`` has the state ``x_k = (h_k, p_k)`` with ``p_k = u_{k-1}`` (the flows of the
previous interval, so that the move penalty ``(u_k - u_{k-1})^T R (u_k - u_{k-1})`` is a stage
cost with a state-control cross term) and the control ``u_k``:

.. math::

    h_{k+1} = h_k + dt B u_k, \qquad p_{k+1} = u_k, \qquad 0 \le u_k \le u_{max},
    \qquad 0 \le h_{k+1} \le h_{max}.

Stage 0 has no state: ``h_0`` and ``u_prev`` are data, folded into the gap constant and the
gradient; the last stage has only ``h_N``. So ``nx = (0, n+m, ..., n+m, n)``, ``nu = n+1``,
``ng = 0``, variables ordered ``[u_0 x_1 u_1 ... x_N]`` and constraints ``[gap_0 gap_1 ...]``,
the layout of CasADi's hpipm interface (``N``, ``nx``, ``nu``, ``ng`` given, no detection).
H and A are constant; a sample changes only the gradient and the bounds, which an SX function
computes from the ~20 numbers of the sample's data.

Conditioning and per-call cost (each measured on the q3 plug closed loop, 60 min):

* flows scaled by ``q_max`` and centred at the middle of their bounds, levels centred at half
  the tank height, cost scaled by 1e-3: without the centring x = 0 (where an interior-point
  method starts) is an empty line and hpipm needs twice the iterations (20 instead of 10);
* infinite bounds replaced by a finite bound no level or flow can reach in the horizon: with
  CasADi's stand-in for infinity (1e8) hpipm does not converge at all at the nominal point;
* no fixed initial state: an ``x_0`` pinned by ``lbx = ubx`` costs the IPM iterations
  (mean 6.0 -> 3.8 per sample once removed);
* ``mu0 = 1e-2`` (mean 3.8 iterations; 5.2 at 1e-3 or 1e-1, 6.8 at 1);
* glibc keeps the solver's per-call workspace (:func:`keep_freed_solver_memory`, -2 ms);
* the QP data from an SX function instead of numpy arrays (-0.9 ms of conversions).

hpipm's own warm start (``warm_start = 1`` with the shifted plan) was measured and does not
help an interior-point method here (mean 4.35 iterations against 3.78 cold), so the default
passes no initial guess; osqp (or hpipm told to warm start through ``solver_options``)
receives the shifted previous plan.

Soft level bounds, exactly and cheaply
--------------------------------------
The soft bounds ``-s <= h_k <= h_max + s``, ``s >= 0`` with the penalty
``rho_1 s + rho_2 s^2`` (tank_mpc.problem) are an exact penalty: if the hard-bounded problem
``0 <= h_k <= h_max`` is feasible and its bound multipliers satisfy ``|lambda| <= rho_1``, its
solution with ``s = 0`` satisfies the KKT conditions of the soft problem (the multiplier of
``s >= 0`` is ``rho_1 - |lambda| >= 0``) and, the problem being convex, is its minimiser.
The hard problem is feasible whenever the measured levels lie within 0..h_max (all flows
zero keep every level where it is). So each sample first solves the hard-bounded QP, in which
the level bounds are plain state bounds (free: the interface bounds every variable anyway),
checks the multipliers when a planned level touches a bound, and only when a measured level
is out of range or a multiplier exceeds ``rho_1`` solves the soft QP, whose slacks are extra
controls (``nu = 2n+1``) and whose bounds are general constraints (``ng = 2n``), about twice
the cost per iteration. Either way the answer is the soft problem's (tests/test_mpc_soft_bounds.py
compares both paths with the slack NLP), and the QP is always feasible.

Solver choice
-------------
Measured with scripts/bench_mpc.py on this machine (2 cores, shared with other work: load
0.3-5 during the runs), q3 plug case, 3 tanks, N = 360, 720 samples of each formulation;
per-sample solve time over the warm samples, median / p95 / max::

    hpipm  Riccati IPM, speed_abs, tol 1e-8        2.6-3.1 / 3.1-3.8 / 5-8 ms    <- chosen
           (4 iterations median, 9 at the plug; closed loop = IPOPT's to 0.27 kg/min;
           3.4 / 5.4 / 14 ms at load 5)
    piqp   sparse proximal IPM, no OCP structure   11.3 / 14-16 / 27-40 ms
    osqp   ADMM with polishing, tol 1e-8 (CasADi re-factorises on every call)
                                                   17 / 25 / 59 ms (on the first layout,
           with x_0 and 1e8 bounds: 373 ms, 165 of 240 solves at its iteration limit)
    fatrop conic plugin with the manual OCP structure: flows hundreds of kg/min off on the
           first layout, aborts (free(): invalid size) on this one: rejected
    daqp   dense active set: one solve 70 s (exact); qpOASES: one solve did not finish in
           10 min. Dense methods on ~4000 variables are out of the question.
    IPOPT  on the collocation NLP (tank_mpc.formulation), warm started: 51-58 ms median
           (7 iterations); with IPOPT's default start (mu_init 0.1, no warm-start point)
           96 ms (15 iterations)

Ratio of medians IPOPT / hpipm: 18-20x on a quiet machine (18.8x in the last run), 16x at
load 5; against IPOPT's default start 28x. Where the QP's ~3 ms go: ~0.53 ms per hpipm
iteration (N = 360, nx = 7, nu = 4; the wheel's BLASFEO is its generic C target, and the
4 states of ``p`` double the cost of a stage: nx = 3 alone would halve it), ~0.25 ms of
per-call set-up inside CasADi's interface, ~0.4 ms in Python (data, conversions, cost).
Tried and rejected: hpipm's warm start, centring on the previous flows (4.35 iterations
against 3.78), blocking 2-3 intervals per stage (partial condensing: -10 % per iteration,
not worth its complexity), other modes and mu0 (speed: 9.8, balance: 5.7 iterations).
"""
from __future__ import annotations

import ctypes
import sys
from typing import Dict, List, Optional, Tuple

import casadi as ca
import numpy as np

from tank_plant.model import LineParams

from .problem import Plan, ProblemData, discrete_model, plan_cost, shift
from .settings import MpcSettings

#: Cost scaling inside the QP (divides the objective); the reported cost is unscaled.
COST_SCALE = 1e-3
#: Safety factor on the exact-penalty test ``|lambda| <= rho_1`` (solver tolerances).
EXACTNESS_MARGIN = 0.9

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_malloc_tuned = False


def keep_freed_solver_memory() -> bool:
    """Keep memory that the solver frees in the process instead of returning it to the OS.

    CasADi's hpipm interface allocates the solver's workspace (about 5 MB for N = 360) on
    every call and frees it on return. glibc hands blocks that large back to the kernel
    (mmap/munmap, heap trimming), so each call page-faults them in again: about 1200 minor
    page faults and 2 ms per solve, as much as the Riccati iterations themselves. Raising
    glibc's mmap and trim thresholds (``mallopt``) keeps those pages in the heap.
    Process-wide and idempotent; a no-op (returns False) where glibc is not available.
    """
    global _malloc_tuned
    if _malloc_tuned:
        return True
    if not sys.platform.startswith('linux'):
        return False
    try:
        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    ok = mallopt(_M_MMAP_THRESHOLD, 32 * 1024 * 1024) == 1    # glibc's maximum on 64 bit
    ok = mallopt(_M_TRIM_THRESHOLD, 512 * 1024 * 1024) == 1 and ok
    _malloc_tuned = ok
    return ok


_HPIPM_STATUS = {0: 'success', 1: 'maximum iterations', 2: 'minimum step length',
                 3: 'NaN in solution', 4: 'inconsistent equality constraints'}


class _OcpQp:
    """One QP of the line in OCP layout, with or without level slacks; built once.

    Stage dimensions: stage 0 has no state (``h_0`` and ``u_prev`` are data, moved into the
    gap constant and the gradient), stages 1..N-1 have ``x_k = (h_k, p_k)``, the last stage
    only ``h_N`` (``p_N`` would carry no cost); stages 0..N-1 have the control
    ``v_k = (u_k, s_k)``. Variables (scaled and centred): ``h~ = h - h_c``,
    ``u~ = (u - u_c) / q_max``, ``p~`` like ``u~``.
    """

    def __init__(self, params: LineParams, settings: MpcSettings, with_slacks: bool):
        self.params = params
        self.settings = settings
        n, m, big_n = params.n_tanks, params.n_flows, settings.horizon_steps
        ns = n if with_slacks else 0
        self.n, self.m, self.ns, self.big_n = n, m, ns, big_n
        self.nxs = [0] + [n + m] * (big_n - 1) + [n]
        self.nus = [m + ns] * big_n + [0]
        self.ngs = [2 * ns] * big_n + [0]
        if big_n == 1:
            self.nxs = [0, n]
        self.scale = params.q_max_kg_min
        sigma = self.scale
        self.n_variables = sum(self.nxs) + sum(self.nus)
        self.n_constraints = sum(self.nxs[1:]) + sum(self.ngs)
        _, self.bd = discrete_model(params, settings.dt_min)
        bd_scaled = self.bd * sigma
        q_w, w_w, r_w = settings.weights(n)
        c = COST_SCALE

        # Index maps: ih[k-1] = h_k (k = 1..N), ip[k-1] = p_k (k = 1..N-1), iu[k] = u_k,
        # i_s[k] = s_k (k = 0..N-1).
        ih, ip, iu, i_s = [], [], [], []
        offset = 0
        for k in range(big_n + 1):
            if k >= 1:
                ih.append(offset + np.arange(n))
                if self.nxs[k] > n:
                    ip.append(offset + n + np.arange(m))
            offset += self.nxs[k]
            if k < big_n:
                iu.append(offset + np.arange(m))
                i_s.append(offset + m + np.arange(ns))
            offset += self.nus[k]
        self.ih, self.iu = np.array(ih), np.array(iu)
        self.ip = np.array(ip).reshape(-1, m)
        self.i_s = np.array(i_s).reshape(big_n, ns)
        ih, ip, iu, i_s = self.ih, self.ip, self.iu, self.i_s

        trip: Tuple[List, List, List] = ([], [], [])

        def add(r, cc, v):
            r = np.asarray(r)
            trip[0].append(r.reshape(-1))
            trip[1].append(np.broadcast_to(cc, r.shape).reshape(-1))
            trip[2].append(np.broadcast_to(v, r.shape).reshape(-1))

        def matrix(rows, cols):
            r, cc, v = (np.concatenate(a) for a in trip)
            for a in trip:
                a.clear()
            return ca.DM.triplet(r.astype(int).tolist(), cc.astype(int).tolist(),
                                 ca.DM(v.astype(float)), rows, cols)

        # Hessian of 0.5 w'Hw + g'w (the report's cost, scaled).
        n_p = ip.shape[0]                                    # = N - 1
        add(ih, ih, 2 * c * q_w)                             # Q on h_1..h_N
        add(iu, iu, 2 * c * sigma ** 2 * (w_w + r_w))        # W and R on u_k
        if n_p:
            add(ip, ip, 2 * c * sigma ** 2 * r_w)            # R on p_k = u_{k-1}, k >= 1
            add(iu[1:], ip, -2 * c * sigma ** 2 * r_w)       # cross terms of R
            add(ip, iu[1:], -2 * c * sigma ** 2 * r_w)
        if ns:
            add(i_s, i_s, 2 * c * settings.level_slack_quadratic_weight)
        self.hess = matrix(self.n_variables, self.n_variables)

        # Rows: gap_k = [h_k + Bd u_k - h_{k+1}; u_k - p_{k+1}], then the stage constraints
        # [h_k + Bd u_k + s_k; h_k + Bd u_k - s_k] on the levels at the end of interval k.
        nz = [(i, j, bd_scaled[i, j]) for i in range(n) for j in range(m) if bd_scaled[i, j]]
        gap_rows, con_rows = [], []
        row = 0
        for k in range(big_n):
            gap_rows.append(row)
            if k >= 1:
                add(row + np.arange(n), ih[k - 1], 1.0)
            for i, j, v in nz:
                add([row + i], [iu[k, j]], v)
            add(row + np.arange(n), ih[k], -1.0)
            if self.nxs[k + 1] > n:
                add(row + n + np.arange(m), iu[k], 1.0)
                add(row + n + np.arange(m), ip[k], -1.0)
            row += self.nxs[k + 1]
            con_rows.append(row)
            for sign in ((1.0, -1.0) if ns else ()):
                if k >= 1:
                    add(row + np.arange(n), ih[k - 1], 1.0)
                for i, j, v in nz:
                    add([row + i], [iu[k, j]], v)
                add(row + np.arange(n), i_s[k], sign)
                row += n
        self.amat = matrix(self.n_constraints, self.n_variables)
        self.gap = np.array(gap_rows)[:, None] + np.arange(n)[None, :]
        self.con = np.array(con_rows)[:, None] + np.arange(ns)[None, :]

        self.g_const = np.zeros(self.n_variables)
        if ns:
            self.g_const[i_s] = c * settings.level_slack_linear_weight
        self.c_level = 2 * c * q_w
        self.c_flow = 2 * c * sigma ** 2 * w_w
        self.c_move = 2 * c * sigma ** 2 * r_w

        self.solver_name = settings.solver_name
        hopts = settings.solver_options.get('hpipm', {})
        #: Only osqp (and hpipm when told to warm start) use the initial guess x0; passing
        #: it to the others would only cost its conversion (~0.15 ms).
        self.uses_initial_guess = (self.solver_name == 'osqp'
                                   or (self.solver_name == 'hpipm'
                                       and bool(hopts.get('warm_start', 0))))
        self.solver = ca.conic('line_mpc_qp' + ('_soft' if ns else ''), self.solver_name,
                               {'h': self.hess.sparsity(), 'a': self.amat.sparsity()},
                               self._solver_options())
        self.level_center = np.asarray(params.heights_m) / 2.0
        self._data_fn = self._build_data_function(self.level_center)

    def _solver_options(self) -> Dict:
        s = self.settings
        name = self.solver_name
        tol = s.tolerance
        structure = {'N': self.big_n, 'nx': self.nxs, 'nu': self.nus, 'ng': self.ngs}
        if name == 'hpipm':
            opts = dict(structure)
            opts['hpipm'] = {'mode': 'speed_abs', 'mu0': 1e-2, 'iter_max': s.iteration_limit,
                             'res_g_max': tol, 'res_b_max': tol, 'res_d_max': tol,
                             'res_m_max': tol, 'warm_start': 0}
        elif name == 'piqp':
            opts = {'piqp': {'max_iter': s.iteration_limit, 'eps_abs': tol, 'eps_rel': tol,
                             'verbose': False}}
        elif name == 'osqp':
            opts = {'warm_start_primal': True, 'warm_start_dual': False,
                    'osqp': {'max_iter': 50 * s.iteration_limit, 'eps_abs': tol,
                             'eps_rel': tol, 'verbose': False, 'polish': True}}
        else:  # pragma: no cover - MpcSettings validates the name
            raise ValueError(f'unknown QP solver {name!r}')
        opts['error_on_fail'] = False
        opts['print_time'] = False
        for key, value in s.solver_options.items():
            if isinstance(value, dict) and isinstance(opts.get(key), dict):
                opts[key] = {**opts[key], **value}
            else:
                opts[key] = value
        return opts

    def _build_data_function(self, level_center: np.ndarray) -> ca.Function:
        """Function from the sample's data to the QP's gradient and bounds (SX, built once).

        Converting numpy arrays to CasADi costs ~45 ns per element, ~0.8 ms for the ~17 000
        numbers of g, lbx, ubx, lba, uba; evaluating this function from the ~20 numbers of
        the data costs a few tens of microseconds and hands DMs straight to the solver.
        Input ``p = [h_0, u_prev, u_max, u_s, h_s, big, level_bounds]``.
        """
        n, m, ns = self.n, self.m, self.ns
        sigma = self.scale
        p = ca.SX.sym('p', 2 * n + 2 * m + 3)
        h0, u_prev, u_max = p[:n], p[n:n + m], p[n + m:n + 2 * m]
        u_s, h_s = p[n + 2 * m], p[n + 2 * m + 1:2 * n + 2 * m + 1]
        big, level_bounds = p[2 * n + 2 * m + 1], p[2 * n + 2 * m + 2]
        hc = ca.DM(level_center)
        heights = ca.DM(self.params.heights_m)
        uc = u_max / 2.0
        h0c = h0 - hc                                  # centred initial levels
        p0 = (u_prev - uc) / sigma                     # scaled, centred previous flows
        offset = ca.mtimes(ca.DM(self.bd), uc)         # level change per interval at u_c

        def put(vector, idx, values):
            """vector[idx] = values, idx an (rows x cols) array, values rows x cols or cols."""
            idx = np.asarray(idx)
            values = ca.SX(values)
            if values.shape != idx.shape:
                values = ca.repmat(ca.reshape(values, 1, idx.shape[1]), idx.shape[0], 1)
            vector[idx.reshape(-1).tolist()] = ca.vec(values.T)

        def row(v):
            return ca.reshape(v, 1, v.numel())

        g = ca.SX(ca.DM(self.g_const))
        put(g, self.ih, row(-ca.DM(self.c_level) * (h_s - hc)))
        put(g, self.iu, row(-ca.DM(self.c_flow) * ((u_s - uc) / sigma)))
        put(g, self.iu[:1], row(-ca.DM(self.c_flow) * ((u_s - uc) / sigma)
                                - ca.DM(self.c_move) * p0))
        nv, na = self.n_variables, self.n_constraints
        lbx = -big * ca.SX.ones(nv)
        ubx = big * ca.SX.ones(nv)
        put(lbx, self.iu, row(-uc / sigma))
        put(ubx, self.iu, row(uc / sigma))
        put(lbx, self.ih, row(level_bounds * (-hc) + (1 - level_bounds) * (-big)))
        put(ubx, self.ih, row(level_bounds * (heights - hc) + (1 - level_bounds) * big))
        lba = ca.SX.zeros(na)
        put(lba, self.gap, row(-offset))
        put(lba, self.gap[:1], row(-offset - h0c))
        uba = ca.SX(lba)
        if ns:
            put(lbx, self.i_s, ca.SX.zeros(1, ns))
            put(lba, self.con, row(-hc - offset))
            put(lba, self.con[:1], row(-hc - offset - h0c))
            put(uba, self.con, row(big * ca.SX.ones(ns)))
            put(lba, self.con + n, row(-big * ca.SX.ones(ns)))
            put(uba, self.con + n, row(heights - hc - offset))
            put(uba, self.con[:1] + n, row(heights - hc - offset - h0c))
        return ca.Function('line_mpc_qp_data', [p], [g, lbx, ubx, lba, uba],
                           ['p'], ['g', 'lbx', 'ubx', 'lba', 'uba'])

    def solve(self, data: ProblemData, big: float, level_bounds: bool,
              guess: Optional[Tuple[np.ndarray, ...]]):
        """Solve in original units; returns (ok, status, iters, flows, levels, slacks, lam).

        ``levels`` are h_0..h_N ((N+1) x n); ``lam()`` returns the multipliers of the level
        bounds of h_1..h_N (N x n, computed on demand: converting them costs ~0.1 ms).
        """
        sigma = self.scale
        level_center = self.level_center
        uc = data.flow_upper_kg_min / 2.0
        p = np.concatenate([data.levels_m, data.prev_flows_kg_min, data.flow_upper_kg_min,
                            [data.flow_setpoint_kg_min], data.level_setpoints_m,
                            [big, 1.0 if level_bounds else 0.0]])
        qp_data = self._data_fn(p)
        args = dict(h=self.hess, a=self.amat, g=qp_data[0], lbx=qp_data[1], ubx=qp_data[2],
                    lba=qp_data[3], uba=qp_data[4])
        if guess is not None and self.uses_initial_guess:
            flows, levels, slacks = guess
            x0 = np.zeros(self.n_variables)
            x0[self.iu] = (flows - uc) / sigma
            x0[self.ip] = x0[self.iu[:-1]]
            x0[self.ih] = levels[1:] - level_center
            if self.ns and slacks is not None:
                x0[self.i_s] = slacks
            args['x0'] = x0
        sol = self.solver(**args)
        stats = self.solver.stats()
        x = np.asarray(sol['x']).reshape(-1)
        ok = bool(stats.get('success', False)) and bool(np.all(np.isfinite(x)))
        raw = stats.get('return_status', stats.get('unified_return_status', 'unknown'))
        status = _HPIPM_STATUS.get(raw, str(raw)) if self.solver_name == 'hpipm' else str(raw)
        iters = stats.get('iter_count', stats.get('iter', -1))
        iters = int(iters) if iters is not None else -1
        flows = uc + sigma * x[self.iu]
        levels = np.vstack([data.levels_m, level_center + x[self.ih]])
        slacks = x[self.i_s] if self.ns else None
        lam_dm = sol['lam_x']
        ih = self.ih

        def lam() -> np.ndarray:
            return np.asarray(lam_dm).reshape(-1)[ih]

        return ok, status, iters, flows, levels, slacks, lam


class StructuredQpMpc:
    """The line MPC as OCP-structured QPs (hard-bounded first, soft when needed)."""

    def __init__(self, params: LineParams, settings: MpcSettings):
        self.params = params
        self.settings = settings
        if settings.keep_solver_memory:
            keep_freed_solver_memory()
        self.soft_bounds = settings.soft_level_bounds
        # With soft bounds: the hard-bounded QP first, the slack QP as the exact fallback.
        # Without: the report's problem, no level bounds at all.
        self.box_qp = _OcpQp(params, settings, with_slacks=False)
        self.soft_qp = _OcpQp(params, settings, with_slacks=True) if self.soft_bounds else None
        self.solver_name = self.box_qp.solver_name
        self._level_center = np.asarray(params.heights_m) / 2.0
        self._heights = np.asarray(params.heights_m)
        self._weights = settings.weights(params.n_tanks)
        self._keep_guess = self.box_qp.uses_initial_guess
        reach = params.q_max_kg_min * settings.horizon_min / min(params.capacities_kg_per_m)
        self._reach = reach
        #: Samples whose answer came from the soft (slack) QP, for telemetry and tests.
        self.soft_solves = 0
        self.reset()

    @property
    def n_variables(self) -> int:
        return self.box_qp.n_variables

    def reset(self) -> None:
        """Forget the warm start."""
        self._guess: Optional[Tuple[np.ndarray, ...]] = None

    def _big_bound(self, data: ProblemData) -> float:
        """A finite stand-in for infinite bounds, far outside any reachable value.

        Interior-point solvers converge badly with huge dummy bounds (CasADi's hpipm default
        replaces infinity by 1e8: 100 iterations without convergence at the nominal steady
        state, against 3 with this bound). A level cannot move more than
        ``q_max T / (rho A)`` within the horizon, so ten times that plus the span of the
        measured levels is never reached.
        """
        span = float(np.max(np.abs(data.levels_m - self._level_center)))
        return 10.0 * (span + max(self.params.heights_m) + self._reach + 1.0)

    def _near_bounds(self, levels: np.ndarray) -> bool:
        """Some planned level within 1 mm of a bound (else its multiplier is ~mu/1e-3 ~ 0)."""
        heights = self._heights
        planned = levels[1:]
        return bool(np.any(planned < 1e-3) or np.any(planned > heights - 1e-3))

    def solve(self, data: ProblemData) -> Plan:
        """Solve one sample; on return the warm start is shifted for the next sample."""
        big = self._big_bound(data)
        heights = self._heights
        iterations = 0
        result = None
        note = ''
        inside = bool(np.all(data.levels_m >= 0.0) and np.all(data.levels_m <= heights))
        if not self.soft_bounds or inside:
            result = self.box_qp.solve(data, big, self.soft_bounds, self._guess)
            iterations += result[2]
            if self.soft_bounds and result[0] and self._near_bounds(result[4]):
                limit = EXACTNESS_MARGIN * COST_SCALE * self.settings.level_slack_linear_weight
                if float(np.max(np.abs(result[6]()))) > limit:
                    note = ' (level-bound multiplier above the penalty: soft QP)'
                    result = None
        else:
            note = ' (measured level out of range: soft QP)'
        if result is None:
            result = self.soft_qp.solve(data, big, False, self._guess)
            iterations += result[2]
            self.soft_solves += 1
        ok, status, _, flows, levels, slacks, _ = result
        if self.soft_bounds and slacks is None:
            slacks = np.zeros((self.settings.horizon_steps, self.params.n_tanks))
        if not self._keep_guess:
            pass                     # no solver of ours uses it: skip the bookkeeping
        elif ok:
            self._guess = (shift(flows), shift(levels), None)
        elif self._guess is not None:
            self._guess = tuple(None if a is None else shift(a) for a in self._guess)
        cost = plan_cost(self.settings, self.params, data, flows, levels, slacks,
                         self._weights)
        return Plan(ok, status + note, iterations, cost, flows, levels, slacks)
