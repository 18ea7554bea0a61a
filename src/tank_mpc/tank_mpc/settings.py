"""Settings of the line MPC, shared by both formulations (report section 3.5)."""
from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Any, Dict, Optional, Sequence, Tuple, Union

import numpy as np

Weight = Union[float, Sequence[float]]

FORMULATIONS = ('ipopt', 'qp')
#: The structure-exploiting QP solver chosen by measurement (see tank_mpc.qp).
DEFAULT_QP_SOLVER = 'hpipm'
#: QP solvers the qp formulation accepts: HPIPM called directly (tank_mpc.hpipm), and CasADi
#: conic plugins: hpipm through CasADi's interface, piqp, osqp (fatrop's conic plugin aborts
#: the process on this QP, daqp and qpOASES are dense: see tank_mpc.qp).
QP_SOLVERS = ('hpipm', 'hpipm_conic', 'piqp', 'osqp')


@dataclass(frozen=True)
class MpcSettings:
    """Tuning and solver settings of :class:`tank_mpc.controller.LineMpc`.

    The defaults are the report's (section 3.5, eq. 32 and 36-38): 10 s samples, a 60 min
    horizon (N = 360), Q = 1000 I, W = 1e-4 I, R = 1e-2 I. Units: minutes, kg/min, m.
    """

    horizon_steps: int = 360
    """Number of control intervals N in the horizon (report: 360, i.e. 60 min of 10 s)."""

    dt_min: float = 1.0 / 6.0
    """Sample time = length of one control interval and collocation element [min]."""

    level_weight: Weight = 1000.0
    """Q of eq. 36 [1/m^2]: a scalar (Q = q I) or one value per tank."""

    flow_weight: Weight = 1e-4
    """W of eq. 37 [1/(kg/min)^2], weight of (q_i - u_s)^2: a scalar or one per flow q_0..q_N."""

    move_weight: Weight = 1e-2
    """R of eq. 38 [1/(kg/min)^2], weight of the move (q_i,j - q_i,j-1)^2: scalar or per flow."""

    formulation: str = 'qp'
    """'ipopt': the report's Radau collocation NLP solved with IPOPT (tank_mpc.formulation);
    'qp': the same problem as a structured QP (tank_mpc.qp)."""

    solver: Optional[str] = None
    """Solver name: 'ipopt' for the 'ipopt' formulation; for 'qp' one of QP_SOLVERS.
    None picks 'ipopt' or DEFAULT_QP_SOLVER."""

    max_iterations: Optional[int] = None
    """Iteration limit of the solver; None uses 3000 for IPOPT and 100 for the QP solvers.
    Reaching it is a failed solve."""

    time_budget_s: float = 2.0
    """Wall-clock budget of one solve [s]. A solve that takes longer is treated as failed
    (IPOPT is also told to stop at it). math.inf disables the check."""

    failures_until_failed: int = 3
    """Consecutive failed solves after which the result reports ``failed`` (the caller should
    then hand over to a fallback structure). Until then the last good plan is followed."""

    soft_level_bounds: bool = True
    """Keep each level within 0..tank height as a soft constraint (a slack per tank and
    interval, penalised below). The report has no level bounds; they are inactive in its
    cases, and the problem stays feasible whatever the initial levels."""

    level_slack_linear_weight: float = 1e5
    """Linear penalty on a level-bound violation [1/m] (exact penalty: large enough that the
    bound holds whenever it can)."""

    level_slack_quadratic_weight: float = 1e5
    """Quadratic penalty on a level-bound violation [1/m^2]."""

    collocation_degree: int = 3
    """Number of Gauss-Radau collocation points per element (report: 3; 'ipopt' only)."""

    tolerance: float = 1e-8
    """Convergence tolerance passed to the solver: IPOPT's ``tol``; the QP solvers' residual
    limits (piqp and osqp ``eps_abs``, ``eps_rel``; hpipm's ``res_*_max``, of which its
    default mode stops on ``res_m_max``, the mean complementarity:
    tank_mpc.qp_conic.HPIPM_OPTIONS)."""

    solver_options: Dict[str, Any] = field(default_factory=dict)
    """Extra options merged into the solver's options: a CasADi plugin dictionary; under
    ``'hpipm'`` the options of both hpipm paths (CasADi's names or HPIPM's own fields for the
    direct one, tank_mpc.hpipm.translate_options)."""

    offset_free: bool = True
    """Estimate before solving (tank_mpc.offset_free, tank_mpc.estimator): the levels and an
    unmeasured outflow per tank with a Kalman filter on the disturbance-augmented model, the
    MPC predicting with the estimated disturbance towards targets that cancel it, and the
    capacity of flows delivered below their setpoints (unmeasured plugs) as their bounds.
    False: the report's MPC, on the measured levels and the conditions' maxima alone."""

    level_noise_m: float = 0.01
    """Kalman filter: standard deviation of the level measurement noise [m] (R)."""

    level_process_noise_m: float = 1e-3
    """Kalman filter: standard deviation of the unexplained level change per sample [m]."""

    disturbance_noise_kg_min: float = 2.0
    """Kalman filter: standard deviation of the disturbance's random-walk step per sample
    [kg/min]: how fast an unmeasured outflow is expected to change."""

    initial_disturbance_std_kg_min: float = 200.0
    """Kalman filter: standard deviation of the disturbance when the estimator starts
    (reset) [kg/min]; the level starts at its measurement with the measurement's variance."""

    capacity_tolerance_kg_min: float = 1.0
    """Capacity estimate: a flow delivered this much below its setpoint reveals its maximum
    [kg/min]."""

    capacity_hold_min: float = 10.0
    """Capacity estimate: minutes an estimated maximum is kept as found before it starts to
    rise (a probe: has the plug gone?)."""

    capacity_probe_rate_kg_min2: float = 12.0
    """Capacity estimate: how fast an estimated maximum rises after the hold [kg/min per
    min]; the default raises it 2 kg/min per 10 s sample, twice the tolerance, so that one
    sample tells whether the plug is still there."""

    capacity_dry_level_m: float = 0.05
    """Capacity estimate: an outflow short of its setpoint while its tank's level is at or
    below this [m] is the tank running dry, not a plug, and reveals nothing."""

    def __post_init__(self):
        if int(self.horizon_steps) != self.horizon_steps or self.horizon_steps < 1:
            raise ValueError(f'horizon_steps must be a positive integer, got '
                             f'{self.horizon_steps!r}')
        if not (math.isfinite(self.dt_min) and self.dt_min > 0):
            raise ValueError(f'dt_min must be finite and positive, got {self.dt_min!r}')
        if self.formulation not in FORMULATIONS:
            raise ValueError(f'formulation must be one of {FORMULATIONS}, got '
                             f'{self.formulation!r}')
        if self.formulation == 'ipopt' and self.solver not in (None, 'ipopt'):
            raise ValueError(f"formulation 'ipopt' is solved with IPOPT, got solver "
                             f'{self.solver!r}')
        if self.formulation == 'qp' and self.solver not in (None,) + QP_SOLVERS:
            raise ValueError(f'QP solver must be one of {QP_SOLVERS}, got {self.solver!r}')
        if self.max_iterations is not None and (int(self.max_iterations) != self.max_iterations
                                                or self.max_iterations < 1):
            raise ValueError(f'max_iterations must be a positive integer or None, got '
                             f'{self.max_iterations!r}')
        if not self.time_budget_s > 0:
            raise ValueError(f'time_budget_s must be positive, got {self.time_budget_s!r}')
        if int(self.failures_until_failed) != self.failures_until_failed \
                or self.failures_until_failed < 1:
            raise ValueError(f'failures_until_failed must be a positive integer, got '
                             f'{self.failures_until_failed!r}')
        for name in ('level_slack_linear_weight', 'level_slack_quadratic_weight'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f'{name} must be finite and >= 0, got {value!r}')
        if self.soft_level_bounds and self.level_slack_quadratic_weight <= 0:
            raise ValueError('level_slack_quadratic_weight must be positive with soft bounds '
                             '(it keeps the QP strictly convex in the slacks)')
        if int(self.collocation_degree) != self.collocation_degree or self.collocation_degree < 1:
            raise ValueError(f'collocation_degree must be a positive integer, got '
                             f'{self.collocation_degree!r}')
        if not (math.isfinite(self.tolerance) and self.tolerance > 0):
            raise ValueError(f'tolerance must be finite and positive, got {self.tolerance!r}')
        for name in ('level_noise_m', 'initial_disturbance_std_kg_min',
                     'capacity_tolerance_kg_min', 'capacity_hold_min',
                     'capacity_probe_rate_kg_min2'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f'{name} must be finite and positive, got {value!r}')
        for name in ('level_process_noise_m', 'disturbance_noise_kg_min',
                     'capacity_dry_level_m'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f'{name} must be finite and >= 0, got {value!r}')

    @property
    def solver_name(self) -> str:
        """The solver actually used."""
        if self.solver is not None:
            return self.solver
        return 'ipopt' if self.formulation == 'ipopt' else DEFAULT_QP_SOLVER

    @property
    def iteration_limit(self) -> int:
        """max_iterations, or the default of the formulation."""
        if self.max_iterations is not None:
            return int(self.max_iterations)
        return 3000 if self.formulation == 'ipopt' else 100

    @property
    def horizon_min(self) -> float:
        """Length of the horizon [min]."""
        return self.horizon_steps * self.dt_min

    def weights(self, n_tanks: int) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Diagonals (Q, W, R) for ``n_tanks`` tanks and ``n_tanks + 1`` flows."""
        return (_diagonal('level_weight', self.level_weight, n_tanks),
                _diagonal('flow_weight', self.flow_weight, n_tanks + 1),
                _diagonal('move_weight', self.move_weight, n_tanks + 1))


def _diagonal(name: str, weight: Weight, size: int) -> np.ndarray:
    values = np.asarray(weight, dtype=float)
    if values.ndim == 0:
        values = np.full(size, float(values))
    if values.shape != (size,):
        raise ValueError(f'{name} needs a scalar or {size} values, got shape {values.shape}')
    if not np.all(np.isfinite(values)) or np.any(values < 0):
        raise ValueError(f'{name} must be finite and >= 0, got {values.tolist()}')
    return values
