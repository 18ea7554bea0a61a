r"""The report's MPC: Gauss-Radau orthogonal collocation NLP solved with IPOPT (section 3.5).

Pure CasADi, no ROS. Built once per (params, settings) with ``nlpsol``; every sample passes
new parameters and bounds and is warm-started from the previous solution shifted by one.

Decision variables, per control interval (finite element) ``k = 0..N-1``, stored interval by
interval: the flows ``u_k`` (``n+1``, constant over the element), the levels at the ``K``
Radau points ``h_{k,1..K}`` (``n K``) and, with soft level bounds, the slacks ``s_{k+1}``
(``n``). The element starts at ``h_{k,0} = h_{k-1,K}`` (the previous element's last point, which
is its end because Radau's last point is 1) and ``h_{0,0}`` is the measured level.

Collocation constraints (report eq. 30 with eq. 15 for M and ``b = dt``):

.. math::

    h_{k,c} = h_{k,0} + dt \sum_{m=1}^{K} M_{cm} f(h_{k,m}, u_k), \qquad c = 1..K,

with ``f(h, u) = B u`` the level rate of :meth:`tank_plant.model.LineParams.flow_to_level_rate`
(report eq. 23). The cost is eq. 32 with ``h_{k+1} = h_{k,K}`` (see tank_mpc.problem); the
level bounds are imposed at the element ends ``h_{k,K}``, which bounds the level over the
whole element because the collocated level is linear in time on this model.

Bounds: ``0 <= u_k <= u_max`` for each flow, ``s >= 0``.

Parameters of the NLP (``p``): ``h_0`` (n), ``u_prev`` (n+1), ``u_s`` (1), ``h_s`` (n),
``d`` (n, the estimated unmeasured outflows: the rate is ``f(h, u + D)`` and the flow targets
``u_s - D``, see tank_mpc.problem); the flow maxima enter as variable bounds, so changing a
plug never rebuilds anything.

Flows are scaled by ``q_max`` of the line and the cost by ``1e-3`` inside the NLP, so IPOPT
sees numbers of order one; the reported cost is in the units of eq. 32.

Warm start: the primal solution and both multiplier vectors of the previous sample, shifted by
one interval, with ``warm_start_init_point``, bound pushes of 1e-9 and ``mu_init = 1e-3``.
Measured on the q3 plug closed loop (scripts/bench_mpc.py): 7 iterations and 51-56 ms median
per sample, against 15 iterations and 96 ms with IPOPT's default start (``mu_init = 0.1``);
the cold first solve takes ~50 ms. IPOPT is told to stop at the time budget
(``max_wall_time``). Success is CasADi's ``stats()['success']``; anything else is a failed
solve for the failure policy of tank_mpc.controller.
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

from tank_plant.model import LineParams

from .collocation import radau_collocation_matrix
from .problem import (Plan, ProblemData, WarmStartMemory, disturbance_offset_matrix, plan_cost,
                      shift)
from .settings import MpcSettings

#: Cost scaling inside the NLP (divides eq. 32); the reported cost is unscaled.
COST_SCALE = 1e-3


class CollocationMpc(WarmStartMemory):
    """Radau collocation NLP of the line, built once, solved per sample with IPOPT."""

    def __init__(self, params: LineParams, settings: MpcSettings):
        self.params = params
        self.settings = settings
        n, m, big_n = params.n_tanks, params.n_flows, settings.horizon_steps
        k_pts = settings.collocation_degree
        self._n, self._m, self._k = n, m, k_pts
        self._flow_scale = params.q_max_kg_min
        soft = settings.soft_level_bounds
        n_slack = n if soft else 0
        self._n_slack = n_slack
        self._stage = m + n * k_pts + n_slack

        q_w, w_w, r_w = self._weights = settings.weights(n)
        coll = radau_collocation_matrix(k_pts)
        b_rate = ca.DM(params.flow_to_level_rate())
        h_sym = ca.SX.sym('h', n)
        u_sym = ca.SX.sym('u', m)
        # f(h, u) of report eq. 23, from the one plant model (flows in kg/min).
        self.level_rate = ca.Function('level_rate', [h_sym, u_sym], [ca.mtimes(b_rate, u_sym)],
                                      ['h', 'u'], ['dhdt'])

        # Decision variables, one column per element: [u_k/scale; h_k,1..K; s_k+1].
        w = ca.SX.sym('w', self._stage, big_n)
        u_scaled = w[:m, :]
        u = self._flow_scale * u_scaled
        h_pts = [w[m + c * n:m + (c + 1) * n, :] for c in range(k_pts)]
        slack = w[m + n * k_pts:, :] if soft else None
        p = ca.SX.sym('p', n + m + 1 + n + n)
        h0, u_prev, u_s, h_s = p[:n], p[n:n + m], p[n + m], p[n + m + 1:n + m + 1 + n]
        # The disturbance as a flow offset D_j = d_1 + ... + d_j (tank_mpc.problem).
        offset_matrix = ca.sparsify(ca.DM(disturbance_offset_matrix(n)))
        flow_offset = ca.mtimes(offset_matrix, p[n + m + 1 + n:])
        u_targets = u_s - flow_offset

        h_end = h_pts[-1]
        h_start = ca.horzcat(h0, h_end[:, :-1])
        rate = self.level_rate.map(big_n)
        u_model = u + ca.repmat(flow_offset, 1, big_n)
        rates = [rate(h_pts[c], u_model) for c in range(k_pts)]
        constraints = []
        for c in range(k_pts):
            rhs = h_start + settings.dt_min * sum(coll[c, j] * rates[j] for j in range(k_pts))
            constraints.append(h_pts[c] - rhs)
        if soft:
            constraints.append(h_end + slack)      # >= 0
            constraints.append(h_end - slack)      # <= height
        g = ca.vec(ca.vertcat(*constraints))
        self._n_con_stage = n * k_pts + (2 * n if soft else 0)

        du = u - ca.horzcat(u_prev, u[:, :-1])
        dev = h_end - ca.repmat(h_s, 1, big_n)
        cost = (ca.sum2(ca.sum1(ca.repmat(ca.DM(q_w), 1, big_n) * dev ** 2))
                + ca.sum2(ca.sum1(ca.repmat(ca.DM(w_w), 1, big_n)
                                  * (u - ca.repmat(u_targets, 1, big_n)) ** 2))
                + ca.sum2(ca.sum1(ca.repmat(ca.DM(r_w), 1, big_n) * du ** 2)))
        if soft:
            cost += (settings.level_slack_linear_weight * ca.sum2(ca.sum1(slack))
                     + settings.level_slack_quadratic_weight * ca.sum2(ca.sum1(slack ** 2)))

        opts = {
            'print_time': False,
            'ipopt.print_level': 0,
            'ipopt.sb': 'yes',
            'ipopt.max_iter': settings.iteration_limit,
            'ipopt.tol': settings.tolerance,
            'ipopt.warm_start_init_point': 'yes',
            'ipopt.warm_start_bound_push': 1e-9,
            'ipopt.warm_start_mult_bound_push': 1e-9,
            'ipopt.mu_init': 1e-3,
        }
        if math.isfinite(settings.time_budget_s):
            opts['ipopt.max_wall_time'] = float(settings.time_budget_s)
        opts.update(settings.solver_options)
        self._opts = opts
        self.solver = ca.nlpsol('line_mpc_collocation', 'ipopt',
                                {'x': ca.vec(w), 'p': p, 'f': COST_SCALE * cost, 'g': g}, opts)

        # Constant parts of the bounds.
        lbg = np.zeros((self._n_con_stage, big_n))
        ubg = np.zeros((self._n_con_stage, big_n))
        if soft:
            ubg[n * k_pts:n * k_pts + n, :] = np.inf
            lbg[n * k_pts + n:, :] = -np.inf
            ubg[n * k_pts + n:, :] = np.asarray(params.heights_m)[:, None]
        self._lbg = lbg.reshape(-1, order='F')
        self._ubg = ubg.reshape(-1, order='F')
        self.reset()

    @property
    def n_variables(self) -> int:
        return self._stage * self.settings.horizon_steps

    def _unpack(self, x: np.ndarray):
        w = x.reshape(self._stage, self.settings.horizon_steps, order='F')
        n, m = self._n, self._m
        flows = (self._flow_scale * w[:m, :]).T
        h_end = w[m + n * (self._k - 1):m + n * self._k, :].T
        slack = w[m + n * self._k:, :].T if self._n_slack else None
        return flows, h_end, slack

    def _initial_guess(self, data: ProblemData):
        """Shifted previous solution, or a constant guess (hold the previous flows)."""
        if self._guess is not None:
            return self._guess
        big_n, n = self.settings.horizon_steps, self._n
        u0 = np.clip(data.prev_flows_kg_min, 0.0, data.flow_upper_kg_min) / self._flow_scale
        w = np.zeros((self._stage, big_n))
        w[:self._m, :] = u0[:, None]
        for c in range(self._k):
            w[self._m + c * n:self._m + (c + 1) * n, :] = data.levels_m[:, None]
        return w.reshape(-1, order='F'), None, None

    def solve(self, data: ProblemData) -> Plan:
        """Solve one sample's NLP; on return the warm start is shifted for the next sample."""
        big_n, n, m = self.settings.horizon_steps, self._n, self._m
        lbx = np.full((self._stage, big_n), -np.inf)
        ubx = np.full((self._stage, big_n), np.inf)
        lbx[:m, :] = 0.0
        ubx[:m, :] = (data.flow_upper_kg_min / self._flow_scale)[:, None]
        if self._n_slack:
            lbx[m + n * self._k:, :] = 0.0
        d = (np.zeros(n) if data.disturbance_kg_min is None
             else np.asarray(data.disturbance_kg_min, dtype=float))
        p = np.concatenate([data.levels_m, data.prev_flows_kg_min,
                            [data.flow_setpoint_kg_min], data.level_setpoints_m, d])
        x0, lam_x0, lam_g0 = self._initial_guess(data)
        args = dict(x0=x0, p=p, lbx=lbx.reshape(-1, order='F'), ubx=ubx.reshape(-1, order='F'),
                    lbg=self._lbg, ubg=self._ubg)
        if lam_x0 is not None:
            args['lam_x0'] = lam_x0
            args['lam_g0'] = lam_g0
        sol = self.solver(**args)
        stats = self.solver.stats()
        x = np.asarray(sol['x']).reshape(-1)
        flows, h_end, slack = self._unpack(x)
        levels = np.vstack([data.levels_m, h_end])
        success = bool(stats.get('success', False))
        status = str(stats.get('return_status', 'unknown'))
        iterations = int(stats.get('iter_count', -1))
        if success:
            lam_x = np.asarray(sol['lam_x']).reshape(-1)
            lam_g = np.asarray(sol['lam_g']).reshape(-1)
            self._guess = (self._shift_flat(x, self._stage), self._shift_flat(lam_x, self._stage),
                           self._shift_flat(lam_g, self._n_con_stage))
        elif self._guess is not None:
            g_x, g_lx, g_lg = self._guess
            self._guess = (self._shift_flat(g_x, self._stage),
                           None if g_lx is None else self._shift_flat(g_lx, self._stage),
                           None if g_lg is None else self._shift_flat(g_lg, self._n_con_stage))
        cost = plan_cost(self.settings, self.params, data, flows, levels, slack,
                         self._weights)
        return Plan(success, status, iterations, cost, flows, levels, slack)

    def _shift_flat(self, v: np.ndarray, rows: int) -> np.ndarray:
        a = v.reshape(rows, self.settings.horizon_steps, order='F').T
        return shift(a).T.reshape(-1, order='F')
