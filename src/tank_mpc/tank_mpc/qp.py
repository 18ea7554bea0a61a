r"""The report's MPC as an OCP-structured QP, solved with a Riccati-based interior-point solver.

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

OCP layout
----------
Interval ``k = 0..N-1`` is stage ``k``: its state is ``x_k = (h_k, p_k)`` with
``p_k = u_{k-1}`` (the flows of the previous interval, so that the move penalty
``(u_k - u_{k-1})^T R (u_k - u_{k-1})`` is a stage cost with a state-control cross term), its
control ``v_k = (u_k, s_k)`` (flows [kg/min], level slacks [m] when there are any):

.. math::

    h_{k+1} = h_k + dt B u_k, \qquad p_{k+1} = u_k, \qquad 0 \le u_k \le u_{max},
    \qquad 0 \le h_{k+1} \le h_{max}.

Stage 0 has no state (``h_0`` and ``u_prev`` are data, folded into the constraint constants
and the gradient), the last stage only ``h_N`` (``p_N`` carries no cost). So
``nx = (0, n+m, ..., n+m, n)``, ``nu = (m+ns, ..., m+ns, 0)``, ``ng = (2 ns, ..., 2 ns, 0)``,
variables ordered ``[v_0 x_1 v_1 ... x_N]`` and constraints ``[gap_0 con_0 gap_1 ...]``
(tank_mpc.ocp_layout, also the layout of CasADi's hpipm interface). H and A are constant
(:func:`hessian`, :func:`constraint_matrix`); a sample changes only the gradient and the
bounds, computed from the sample's data by :func:`qp_data_function`.

Who solves it
-------------
The default solver ``hpipm`` is HPIPM called directly (tank_mpc.hpipm): tank_mpc.qp_staging's
StagedQp splits H and A into the stage matrices once, with numpy, and a sample is one call into
HPIPM on buffers allocated once. The same QP through CasADi's conic interface (``hpipm_conic``,
``piqp``, ``osqp``) goes through one CasADi Function (tank_mpc.qp_conic.plan_function). Both
take the same options (``settings.solver_options['hpipm']``, CasADi's names) and return the
same plans (src/tank_mpc/test/test_tank_mpc_hpipm.py); what each costs to build and per
sample is in docs/mpc_benchmark.md. CasADi's interface, built once, took 21-27 s at 20 tanks:
it assigns each stage's block pattern into one growing sparse matrix (N^2), and per call it
allocates HPIPM's workspace and projects all of H and A onto the stage blocks again.

What the solver sees, and why
-----------------------------
Iteration counts below are means per sample on the q3 plug closed loop (3 tanks, 720
samples; timings: docs/mpc_benchmark.md).

* Scaled, centred variables ``u~ = (u - u_max/2) / q_max``, ``p~`` likewise,
  ``h~ = h - h_max/2``, and the cost times ``COST_SCALE``. hpipm starts at ``x = 0``, which
  centred is the middle of the box: 3.9 iterations, against 37 from the corner
  ``u = 0, h = 0`` of the uncentred variables.
* Bounds without meaning (``p``, the levels without level bounds, one side of the soft rows)
  are infinite; both paths declare every variable as bounded and pass them on as 1e8
  (:data:`INFINITE_BOUND`). A finite bound just out of reach, tried instead, saved nothing
  (3.9 iterations either way) and kept the closed loop further from IPOPT's (0.27 against
  0.04 kg/min); leaving those variables unbounded, which only the direct path can, moved
  the plans by up to 2e-6 m (the tests against the collocation NLP allow 1e-6 m).
* ``h_0`` is data, not a variable pinned by ``lbx = ubx`` (a box of width zero, which an
  interior point can only approach).
* No initial guess for hpipm: its warm start takes the primal point only and moves it 0.1
  (scaled) into the interior wherever it is closer to a bound, so the shifted previous plan
  needs 4.8 iterations against 3.9 from the centred cold start. osqp, or hpipm told to warm
  start through ``solver_options``, gets the previous plan shifted by one sample.
* The sample's data (the numbers of ProblemData) become the QP's vectors through one CasADi
  SX Function (:func:`qp_data_function`), evaluated through a FunctionBuffer on numpy arrays
  allocated once: no conversion of the ~4000-number vectors of the QP per sample.

Per solve, CasADi's conic interfaces allocate the solver's workspace and free it on return
(the direct path keeps its own). That the allocator keeps those pages for the next solve,
rather than returning them to the kernel, is up to the process:
tank_mpc.process_memory.keep_freed_solver_memory sets it, process-wide, and the MPC node
calls it in its ``main`` (a library must not retune the allocator of the process that
imports it).

Soft level bounds, exactly and cheaply
--------------------------------------
The soft bounds ``-s <= h_k <= h_max + s``, ``s >= 0`` with the penalty
``rho_1 s + rho_2 s^2`` (tank_mpc.problem) are an exact penalty: if the hard-bounded problem
``0 <= h_k <= h_max`` is feasible and its bound multipliers satisfy ``|lambda| <= rho_1``, its
solution with ``s = 0`` satisfies the KKT conditions of the soft problem (the multiplier of
``s >= 0`` is ``rho_1 - |lambda| >= 0``) and, the problem being convex, is its minimiser.
The hard problem is feasible whenever the measured levels lie within 0..h_max (all flows
zero keep every level where it is). So each sample first solves the hard-bounded QP, in which
the level bounds are plain state bounds, checks its largest level-bound multiplier, and only
when a measured level is out of range or that multiplier exceeds ``rho_1`` solves the soft
QP, whose slacks are extra controls (``nu = 2n+1``) and whose bounds are general constraints
(``ng = 2n``), about twice the cost per iteration. Either way the answer is the soft
problem's (tests/test_mpc_soft_bounds.py compares both paths with the slack NLP), and the QP
is always feasible.

Solver choice: hpipm (Riccati recursion over the stages, so its cost per iteration grows
linearly with N) in its ``speed_abs`` mode, ``mu0 = 1e-2`` (tank_mpc.qp_conic.HPIPM_OPTIONS).
The solve times of
hpipm, piqp, osqp and IPOPT on the same closed loop, measured side by side, and the build
times are in docs/mpc_benchmark.md (``scripts/bench_mpc.py --write-doc``). fatrop's conic
plugin aborts on this QP and the dense solvers (daqp, qpOASES) do not finish in useful time
at ~4000 variables, so QP_SOLVERS leaves them out.
"""
from __future__ import annotations

from dataclasses import dataclass
import time
from typing import List, Optional, Tuple

import casadi as ca
import numpy as np

from tank_plant.model import LineParams

from .hpipm import STATUS as HPIPM_STATUS
from .problem import (Plan, ProblemData, WarmStartMemory, discrete_model,
                      disturbance_offset_matrix, plan_cost, shift)
from .ocp_layout import _data_slices, ocp_layout, OcpLayout
from .qp_conic import options_key, plan_function, solver_options
from .qp_staging import StagedQp
from .settings import MpcSettings

#: Cost scaling inside the QP (multiplies eq. 32); the reported cost is unscaled.
COST_SCALE = 1e-3
#: Safety factor on the exact-penalty test ``|lambda| <= rho_1`` (solver tolerances).
EXACTNESS_MARGIN = 0.9


# --- assembly --------------------------------------------------------------------------------


class _Triplets:
    """Nonzeros (row, column, value) of a sparse matrix, added as broadcastable arrays."""

    def __init__(self):
        self._parts: List[Tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def add(self, rows, cols, values) -> None:
        self._parts.append(tuple(np.ravel(a) for a in np.broadcast_arrays(rows, cols, values)))

    def matrix(self, n_rows: int, n_cols: int) -> ca.DM:
        rows, cols, values = (np.concatenate(a) for a in zip(*self._parts))
        return ca.DM.triplet(rows.astype(int).tolist(), cols.astype(int).tolist(),
                             ca.DM(values.astype(float)), n_rows, n_cols)


def hessian(layout: OcpLayout, settings: MpcSettings, weights, flow_scale: float) -> ca.DM:
    r"""H of the scaled objective ``0.5 w^T H w + g^T w`` (eq. 32 times ``c = COST_SCALE``).

    With ``u = u_c + \sigma u~`` (``\sigma = q_max``) the cost's quadratic part is, per interval,
    ``c [h~^T Q h~ + \sigma^2 u~^T W u~ + \sigma^2 (u~ - p~)^T R (u~ - p~) + \rho_2 s^T s]``
    (for ``k = 0`` the move's ``p~_0`` is data), so H holds ``2cQ`` on each ``h``,
    ``2c\sigma^2 (W + R)`` on each ``u``, ``2c\sigma^2 R`` on each ``p``, ``-2c\sigma^2 R``
    between ``u_k`` and ``p_k`` and ``2c\rho_2`` on each slack.
    """
    q_w, w_w, r_w = weights
    c, sigma2 = COST_SCALE, flow_scale ** 2
    t = _Triplets()
    t.add(layout.h, layout.h, 2 * c * q_w)
    t.add(layout.u, layout.u, 2 * c * sigma2 * (w_w + r_w))
    t.add(layout.p, layout.p, 2 * c * sigma2 * r_w)
    t.add(layout.u[1:], layout.p, -2 * c * sigma2 * r_w)
    t.add(layout.p, layout.u[1:], -2 * c * sigma2 * r_w)
    t.add(layout.s, layout.s, 2 * c * settings.level_slack_quadratic_weight)
    return t.matrix(layout.n_variables, layout.n_variables)


def constraint_matrix(layout: OcpLayout, bd_scaled: np.ndarray) -> ca.DM:
    r"""A of the scaled constraints, one row block per interval ``k``:

    * level rows: ``h~_k + \sigma B_d u~_k - h~_{k+1}`` (``= -B_d u_c``; for ``k = 0``, where
      ``h~_0`` is data, ``= -B_d u_c - h~_0``);
    * move rows: ``u~_k - p~_{k+1}`` (``= 0``);
    * soft rows: ``h~_k + \sigma B_d u~_k + s_{k+1}`` and ``h~_k + \sigma B_d u~_k - s_{k+1}``,
      the level at the end of interval k with its slack (bounds in :func:`qp_data_function`).

    ``bd_scaled`` is ``\sigma B_d`` (n x m); only its nonzeros enter A.
    """
    t = _Triplets()
    tank, flow = np.nonzero(bd_scaled)

    def level_at_end_of_interval(rows: np.ndarray) -> None:
        t.add(rows[1:], layout.h[:-1], 1.0)       # h~_k, k >= 1
        t.add(rows[:, tank], layout.u[:, flow], bd_scaled[tank, flow])

    level_at_end_of_interval(layout.level_rows)
    t.add(layout.level_rows, layout.h, -1.0)
    t.add(layout.move_rows, layout.u[:-1], 1.0)
    t.add(layout.move_rows, layout.p, -1.0)
    ns = layout.s.shape[1]
    if ns:
        for sign, rows in ((1.0, layout.soft_rows), (-1.0, layout.soft_rows + ns)):
            level_at_end_of_interval(rows)
            t.add(rows, layout.s, sign)
    return t.matrix(layout.n_constraints, layout.n_variables)


def _put(vector: ca.SX, index: np.ndarray, values) -> None:
    """``vector[index] = values``; ``values`` holds one row of ``index`` (repeated) or all."""
    index = np.ravel(index)
    if index.size == 0:
        return
    values = ca.vec(ca.SX(values))
    if values.numel() != index.size:
        values = ca.repmat(values, index.size // values.numel(), 1)
    vector[index.tolist()] = values


def qp_data_function(layout: OcpLayout, params: LineParams, settings: MpcSettings,
                     weights, level_bounds: bool, disturbance: bool = False) -> ca.Function:
    r"""SX function from a sample's data (ProblemData packed) to ``g, lbx, ubx, lba, uba``.

    With ``u_c = u_max / 2``, ``h_c = h_max / 2``, ``h~_0 = h_0 - h_c``,
    ``p~_0 = (u_prev - u_c) / \sigma``, the disturbance's flow offset ``D`` and the flow
    targets ``u_{s,j} = u_s - D_j`` (tank_mpc.problem; ``D = 0`` unless ``disturbance``, which
    appends ``d`` to the data) and ``o = B_d (u_c + D)`` (level change per interval at
    ``u_c``, disturbance included):

    * ``g``: ``-2cQ (h_s - h_c)`` on each ``h``, ``-2c\sigma W (u_{s,j} - u_c)`` on each ``u``,
      plus ``-2c\sigma^2 R p~_0`` on ``u_0``, ``c \rho_1`` on each slack;
    * flows ``-u_c/\sigma <= u~ <= u_c/\sigma``; levels ``-h_c <= h~ <= h_max - h_c`` with
      ``level_bounds``; slacks ``>= 0``;
    * level rows ``= -o`` (``-o - h~_0`` for k = 0), move rows ``= 0``; soft rows
      ``>= -h_c - o`` and ``<= h_max - h_c - o`` (``- h~_0`` for k = 0).

    All other bounds are infinite (the solvers are given :data:`INFINITE_BOUND` for them).
    """
    n, m = params.n_tanks, params.n_flows
    sigma = params.q_max_kg_min
    c = COST_SCALE
    q_w, w_w, r_w = (ca.DM(w) for w in weights)
    _, bd = discrete_model(params, settings.dt_min)
    heights = ca.DM(params.heights_m)
    h_c = heights / 2.0

    where = _data_slices(n, m, disturbance)
    data = ca.SX.sym('data', max(w.stop for w in where.values()))
    h0, u_prev = data[where['levels_m']], data[where['prev_flows_kg_min']]
    u_max, u_s = data[where['flow_upper_kg_min']], data[where['flow_setpoint_kg_min']]
    h_s = data[where['level_setpoints_m']]
    u_c = u_max / 2.0
    h0_c = h0 - h_c
    p0 = (u_prev - u_c) / sigma
    if disturbance:
        # D_j = d_1 + ... + d_j: a lower triangular sum (tank_mpc.problem).
        cumulative = ca.sparsify(ca.DM(disturbance_offset_matrix(n)))
        flow_offset = ca.mtimes(cumulative, data[where['disturbance_kg_min']])
        offset = ca.mtimes(ca.DM(bd), u_c + flow_offset)
        u_s = u_s - flow_offset
    else:
        offset = ca.mtimes(ca.DM(bd), u_c)

    nv, na = layout.n_variables, layout.n_constraints
    g = ca.SX.zeros(nv)
    _put(g, layout.h, -2 * c * q_w * (h_s - h_c))
    _put(g, layout.u, -2 * c * sigma * w_w * (u_s - u_c))
    _put(g, layout.u[:1], -2 * c * sigma * w_w * (u_s - u_c) - 2 * c * sigma ** 2 * r_w * p0)
    _put(g, layout.s, c * settings.level_slack_linear_weight * ca.DM.ones(layout.s.shape[1]))

    lbx, ubx = -ca.inf * ca.SX.ones(nv), ca.inf * ca.SX.ones(nv)
    _put(lbx, layout.u, -u_c / sigma)
    _put(ubx, layout.u, u_c / sigma)
    if level_bounds:
        _put(lbx, layout.h, -h_c)
        _put(ubx, layout.h, heights - h_c)
    _put(lbx, layout.s, ca.DM.zeros(layout.s.shape[1]))

    lba, uba = ca.SX.zeros(na), ca.SX.zeros(na)
    for bound in (lba, uba):
        _put(bound, layout.level_rows, -offset)
        _put(bound, layout.level_rows[:1], -offset - h0_c)
    ns = layout.s.shape[1]
    if ns:
        lower, upper = layout.soft_rows, layout.soft_rows + ns
        _put(lba, lower, -h_c - offset)
        _put(lba, lower[:1], -h_c - offset - h0_c)
        _put(uba, lower, ca.inf * ca.DM.ones(ns))
        _put(lba, upper, -ca.inf * ca.DM.ones(ns))
        _put(uba, upper, heights - h_c - offset)
        _put(uba, upper[:1], heights - h_c - offset - h0_c)
    return ca.Function('line_mpc_qp_data', [data], [g, lbx, ubx, lba, uba],
                       ['data'], ['g', 'lbx', 'ubx', 'lba', 'uba'])


# --- solving ---------------------------------------------------------------------------------

@dataclass
class QpSolution:
    """One solve of a line QP, in the plant's units."""

    success: bool
    """The evaluation returned 0, the solver reports success and the plan is finite."""
    status: str
    """The solver's return status."""
    iterations: int
    """Solver iterations (-1 where the plugin does not report them)."""
    flows_kg_min: np.ndarray
    """N x (n+1): ``u_0..u_{N-1}``."""
    levels_m: np.ndarray
    """(N+1) x n: ``h_0`` (measured) .. ``h_N``."""
    slacks_m: Optional[np.ndarray]
    """N x n: ``s_1..s_N`` (None for the QP without slacks)."""
    level_multiplier: float
    """Largest ``|lambda|`` of the level bounds (0 without them), scaled cost per metre."""


class LineQp:
    """One QP of the line in OCP layout, with or without level slacks; built once.

    Solved by HPIPM directly (tank_mpc.qp_staging.StagedQp, solver ``hpipm``) or through a
    CasADi conic plugin (``hpipm_conic``, ``piqp``, ``osqp``): the same H, A and per-sample
    vectors.
    """

    def __init__(self, params: LineParams, settings: MpcSettings, with_slacks: bool):
        n, m = params.n_tanks, params.n_flows
        self.params = params
        self.with_slacks = with_slacks
        self.layout = ocp_layout(n, m, settings.horizon_steps, n if with_slacks else 0)
        #: The hard-bounded QP carries the level bounds as state bounds; the soft QP as its
        #: general constraints; without soft bounds there are none (the report's problem).
        self.level_bounds = settings.soft_level_bounds and not with_slacks
        weights = settings.weights(n)
        _, bd = discrete_model(params, settings.dt_min)
        self.hess = hessian(self.layout, settings, weights, params.q_max_kg_min)
        self.amat = constraint_matrix(self.layout, bd * params.q_max_kg_min)
        self.solver_name = settings.solver_name
        opts = solver_options(settings, self.layout)
        #: Only osqp (and hpipm when told to warm start) use the initial guess.
        self.uses_initial_guess = (self.solver_name == 'osqp'
                                   or (options_key(self.solver_name) == 'hpipm'
                                       and bool(opts['hpipm'].get('warm_start', 0))))
        data_fn = qp_data_function(self.layout, params, settings, weights, self.level_bounds,
                                   disturbance=True)
        self._data_slices = _data_slices(n, m, disturbance=True)
        self._level_center = np.asarray(params.heights_m) / 2.0
        suffix = '_soft' if with_slacks else ''
        start = time.perf_counter()
        if self.solver_name == 'hpipm':
            self.staged = StagedQp(self.layout, self.hess, self.amat, opts['hpipm'])
            evaluated = data_fn
        else:
            self.staged = None
            conic_name = 'hpipm' if self.solver_name == 'hpipm_conic' else self.solver_name
            solver = ca.conic('line_mpc_qp' + suffix, conic_name,
                              {'h': self.hess.sparsity(), 'a': self.amat.sparsity()}, opts)
            evaluated = plan_function('line_mpc_plan' + suffix, solver, data_fn, self.hess,
                                      self.amat, self.layout)
        #: Wall time of setting up the solver [s]: for ``hpipm_conic`` most of the build
        #: (CasADi's hpipm interface assembles the block patterns of all N stages one by one,
        #: which grows with N^2); for ``hpipm`` the stage split and HPIPM's workspace.
        self.solver_setup_s = time.perf_counter() - start
        # Evaluated in place on arrays allocated once (the buffer keeps raw pointers to them:
        # they must live as long as it and never be reallocated).
        self._function = evaluated
        self._buffer, self._evaluate = evaluated.buffer()
        self._inputs = [np.zeros(evaluated.nnz_in(i)) for i in range(evaluated.n_in())]
        self._outputs = [np.zeros(evaluated.nnz_out(i)) for i in range(evaluated.n_out())]
        for i, array in enumerate(self._inputs):
            self._buffer.set_arg(i, memoryview(array))
        for i, array in enumerate(self._outputs):
            self._buffer.set_res(i, memoryview(array))

    @property
    def n_variables(self) -> int:
        return self.layout.n_variables

    def _initial_guess(self, data: ProblemData,
                       guess: Optional[Tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
        """The guess in the solver's variables: zero (the centred middle of the box) when
        there is none or the solver takes none."""
        x0 = np.zeros(self.n_variables)
        if guess is None or not self.uses_initial_guess:
            return x0
        flows, levels = guess
        lay = self.layout
        x0[lay.u] = (flows - data.flow_upper_kg_min / 2.0) / self.params.q_max_kg_min
        x0[lay.p] = x0[lay.u[:-1]]
        x0[lay.h] = levels[1:] - self._level_center
        return x0

    def _solve_variables(self, x0: np.ndarray):
        """``(ok, status, iterations, w, lam_w)`` for the packed data in ``self._inputs[0]``."""
        if self.staged is not None:
            self._evaluate()
            g, lbx, ubx, lba, uba = self._outputs
            raw, iterations, w, lam_w = self.staged.solve(
                g, lbx, ubx, lba, uba, x0 if self.uses_initial_guess else None)
            return raw == 0, HPIPM_STATUS.get(raw, str(raw)), iterations, w, lam_w
        self._inputs[1][:] = x0
        self._evaluate()
        stats = self._buffer.stats()
        raw = stats.get('return_status', stats.get('unified_return_status', 'unknown'))
        status = (HPIPM_STATUS.get(raw, str(raw)) if self.solver_name == 'hpipm_conic'
                  else str(raw))
        iterations = stats.get('iter_count', stats.get('iter', -1))
        ok = self._buffer.ret() == 0 and bool(stats.get('success', False))
        w, lam_w, _ = self._outputs
        return ok, status, int(iterations) if iterations is not None else -1, w, lam_w

    def solve(self, data: ProblemData,
              guess: Optional[Tuple[np.ndarray, np.ndarray]] = None) -> QpSolution:
        """Solve for one sample; ``guess`` = (flows N x m, levels (N+1) x n) or None."""
        packed = self._inputs[0]
        for field_name, where in self._data_slices.items():
            value = getattr(data, field_name)
            packed[where] = 0.0 if value is None else value    # no disturbance: d = 0
        ok, status, iterations, w, lam_w = self._solve_variables(
            self._initial_guess(data, guess))
        lay = self.layout
        big_n, n = lay.h.shape
        flows = data.flow_upper_kg_min / 2.0 + self.params.q_max_kg_min * w[lay.u]
        levels = np.vstack([data.levels_m, self._level_center + w[lay.h]])
        multiplier = float(np.max(np.abs(lam_w[lay.h]))) if self.level_bounds else 0.0
        return QpSolution(
            success=ok and bool(np.all(np.isfinite(flows))),
            status=status, iterations=iterations,
            flows_kg_min=flows, levels_m=levels,
            slacks_m=w[lay.s].copy() if self.with_slacks else None,
            level_multiplier=multiplier)


class StructuredQpMpc(WarmStartMemory):
    """The line MPC as OCP-structured QPs (hard-bounded first, soft when needed)."""

    def __init__(self, params: LineParams, settings: MpcSettings):
        self.params = params
        self.settings = settings
        self.soft_bounds = settings.soft_level_bounds
        # With soft bounds: the hard-bounded QP first, the slack QP as the exact fallback.
        # Without: the report's problem, no level bounds at all.
        self.box_qp = LineQp(params, settings, with_slacks=False)
        self.soft_qp = LineQp(params, settings, with_slacks=True) if self.soft_bounds else None
        self.solver_name = self.box_qp.solver_name
        self._heights = np.asarray(params.heights_m)
        self._weights = settings.weights(params.n_tanks)
        self._multiplier_limit = (EXACTNESS_MARGIN * COST_SCALE
                                  * settings.level_slack_linear_weight)
        #: Samples whose answer came from the soft (slack) QP, for telemetry and tests.
        self.soft_solves = 0
        self.reset()

    @property
    def n_variables(self) -> int:
        return self.box_qp.n_variables

    @property
    def solver_setup_s(self) -> float:
        """Wall time CasADi spent setting up the solvers of both QPs [s]."""
        return self.box_qp.solver_setup_s + (self.soft_qp.solver_setup_s if self.soft_qp else 0.0)

    def solve(self, data: ProblemData) -> Plan:
        """Solve one sample; on return the warm start is shifted for the next sample."""
        solution: Optional[QpSolution] = None
        iterations = 0
        note = ''
        inside = bool(np.all(data.levels_m >= 0.0) and np.all(data.levels_m <= self._heights))
        if not self.soft_bounds or inside:
            solution = self.box_qp.solve(data, self._guess)
            iterations += solution.iterations
            if (self.soft_bounds and solution.success
                    and solution.level_multiplier > self._multiplier_limit):
                note = ' (level-bound multiplier above the penalty: soft QP)'
                solution = None
        else:
            note = ' (measured level out of range: soft QP)'
        if solution is None:
            solution = self.soft_qp.solve(data, self._guess)
            iterations += solution.iterations
            self.soft_solves += 1
        slacks = solution.slacks_m
        if self.soft_bounds and slacks is None:
            slacks = np.zeros((self.settings.horizon_steps, self.params.n_tanks))
        if self.box_qp.uses_initial_guess:
            if solution.success:
                self._guess = (shift(solution.flows_kg_min), shift(solution.levels_m))
            elif self._guess is not None:
                self._guess = (shift(self._guess[0]), shift(self._guess[1]))
        cost = plan_cost(self.settings, self.params, data, solution.flows_kg_min,
                         solution.levels_m, slacks, self._weights)
        return Plan(solution.success, solution.status + note, iterations, cost,
                    solution.flows_kg_min, solution.levels_m, slacks)
