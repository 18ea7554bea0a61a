"""The OCP-structured QP of tank_mpc.qp through CasADi's conic interface: the solvers' options
and the one CasADi Function per solve.

``hpipm_conic``, ``piqp`` and ``osqp`` solve the same QP as the direct HPIPM path
(tank_mpc.hpipm) from the same settings: ``settings.solver_options`` under
:func:`options_key`, CasADi's option names.
"""
from __future__ import annotations

from typing import Dict

import casadi as ca

from .ocp_layout import OcpLayout
from .settings import MpcSettings

#: hpipm's options besides the limits taken from the settings (tolerance, iterations);
#: ``settings.solver_options['hpipm']`` overrides them. ``speed_abs`` computes no residuals
#: and stops when the mean complementarity falls below ``res_m_max`` (= tolerance, in the
#: scaled cost). Chosen by iterations per sample (mean, q3 plug closed loop, module docstring):
#: mu0 = 1e-2: 3.9; 3e-3: 4.2; 3e-2: 4.7; modes speed 7.8, balance 5.9 (both check residuals).
HPIPM_OPTIONS = {'mode': 'speed_abs', 'mu0': 1e-2, 'warm_start': 0}


def options_key(solver_name: str) -> str:
    """The key of ``solver_name``'s options in ``settings.solver_options``: ``'hpipm'`` for
    both hpipm paths (called directly and ``hpipm_conic``), else the solver's name."""
    return 'hpipm' if solver_name in ('hpipm', 'hpipm_conic') else solver_name


def solver_options(settings: MpcSettings, layout: OcpLayout) -> Dict:
    """CasADi conic options of ``settings.solver_name``, ``settings.solver_options`` merged in.

    hpipm gets the OCP structure, HPIPM_OPTIONS and ``tolerance`` as its residual limits
    (which its other modes use); piqp and osqp ``tolerance`` as ``eps_abs`` and ``eps_rel``.
    CasADi's names of hpipm's options: casadi/interfaces/hpipm/hpipm_interface.cpp.
    """
    name, tol = settings.solver_name, settings.tolerance
    if options_key(name) == 'hpipm':
        opts = {'N': len(layout.nx) - 1, 'nx': list(layout.nx), 'nu': list(layout.nu),
                'ng': list(layout.ng),
                'hpipm': dict(HPIPM_OPTIONS, iter_max=settings.iteration_limit,
                              res_g_max=tol, res_b_max=tol, res_d_max=tol, res_m_max=tol)}
    elif name == 'piqp':
        opts = {'piqp': {'max_iter': settings.iteration_limit, 'eps_abs': tol,
                         'eps_rel': tol, 'verbose': False}}
    elif name == 'osqp':
        opts = {'warm_start_primal': True, 'warm_start_dual': False,
                'osqp': {'max_iter': 50 * settings.iteration_limit, 'eps_abs': tol,
                         'eps_rel': tol, 'verbose': False, 'polish': True}}
    else:  # pragma: no cover - MpcSettings validates the name
        raise ValueError(f'unknown QP solver {name!r}')
    opts['error_on_fail'] = False
    opts['print_time'] = False
    for key, value in settings.solver_options.items():
        if isinstance(value, dict) and isinstance(opts.get(key), dict):
            opts[key] = {**opts[key], **value}
        else:
            opts[key] = value
    return opts


def plan_function(name: str, solver: ca.Function, data_fn: ca.Function, hess: ca.DM,
                  amat: ca.DM, layout: OcpLayout) -> ca.Function:
    """Function ``(data, x0) -> (x, lam_x, lam_a)``: one QP through a CasADi conic solver.

    ``x`` is the solution in the solver's variables, ``lam_x`` the multipliers of their
    bounds; ``x0`` the initial guess.
    """
    data = ca.MX.sym('data', data_fn.size1_in(0))
    x0 = ca.MX.sym('x0', layout.n_variables)
    g, lbx, ubx, lba, uba = data_fn(data)
    sol = solver(h=hess, a=amat, g=g, lbx=lbx, ubx=ubx, lba=lba, uba=uba, x0=x0)
    # lam_a is an output although nothing reads it: CasADi's hpipm interface writes the
    # dynamics multipliers without checking for a null output and crashes without it.
    return ca.Function(name, [data, x0], [sol['x'], sol['lam_x'], sol['lam_a']],
                       ['data', 'x0'], ['x', 'lam_x', 'lam_a'])
