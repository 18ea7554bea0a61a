r"""HPIPM's OCP QP solver called directly: the problem set up once, one C call per sample.

HPIPM (Frison and Diehl, a Riccati-based interior point method for optimal control QPs)
solves, over stages ``k = 0..N`` with states ``x_k`` and controls ``u_k``,

.. math::

    \min \sum_k \tfrac12 \begin{bmatrix}u_k\\x_k\end{bmatrix}^T
                 \begin{bmatrix}R_k & S_k\\S_k^T & Q_k\end{bmatrix}
                 \begin{bmatrix}u_k\\x_k\end{bmatrix} + r_k^T u_k + q_k^T x_k
    \quad\text{s.t.}\quad x_{k+1} = A_k x_k + B_k u_k + b_k,\;
    \underline{b}_k \le (u_k, x_k)_{idxb} \le \overline{b}_k,\;
    \underline{g}_k \le C_k x_k + D_k u_k \le \overline{g}_k.

Why not through CasADi's ``conic('hpipm')``: that interface derives the stage blocks from
the sparsity of the whole QP at construction, assigning each stage's dense block into one
growing sparse matrix (its time grows with N^2: 21-27 s for 20 tanks at N = 360 here,
docs/mpc_benchmark.md), and on every call it allocates HPIPM's workspace, projects the whole
H and A onto the blocks again and bounds every variable (infinite bounds as 1e8). Here the
dimensions, the bounded indices and the workspace are set up once (milliseconds), and a solve
is one ``d_ocp_qp_set_all`` from buffers allocated once, ``d_ocp_qp_ipm_solve`` and
``d_ocp_qp_sol_get_all``.

The library is the one CasADi's wheel ships (``casadi/libhpipm.so`` with its headers in
``casadi/include``, the same build ``conic('hpipm')`` uses), bound with ctypes against those
headers' declarations. This module is only the binding: which QP it solves is
tank_mpc.qp's business.
"""
from __future__ import annotations

import ctypes
from dataclasses import dataclass
import os
from typing import Dict, Mapping, Optional, Sequence, Tuple

import numpy as np

#: hpipm_mode (hpipm_common.h).
MODES = {'speed_abs': 0, 'speed': 1, 'balance': 2, 'robust': 3}
#: hpipm_status (hpipm_common.h).
STATUS = {0: 'success', 1: 'maximum iterations', 2: 'minimum step length',
          3: 'NaN in solution', 4: 'inconsistent equality constraints'}

#: Fields of ``d_ocp_qp_ipm_arg_set`` and their C types (hpipm_d_ocp_qp_ipm.h). HPIPM exits
#: the process on an unknown field, so names are checked here first.
_ARG_FIELDS = {
    **{name: ctypes.c_double for name in (
        'mu0', 'alpha_min', 'tol_stat', 'tol_eq', 'tol_ineq', 'tol_comp', 'tol_dual_gap',
        'reg_prim', 'lam_min', 't_min', 'tau_min', 'lam0_min', 't0_min')},
    **{name: ctypes.c_int for name in (
        'iter_max', 'warm_start', 'pred_corr', 'cond_pred_corr', 'ric_alg',
        'comp_dual_sol_eq', 'comp_res_exit', 'comp_res_pred', 'split_step',
        'var_init_scheme', 't_lam_min', 't0_init', 'update_fact_exit')},
}
#: CasADi's names for some of them (casadi/interfaces/hpipm), accepted as synonyms so that
#: options written for ``conic('hpipm')`` mean the same here.
CASADI_ARG_NAMES = {'res_g_max': 'tol_stat', 'res_b_max': 'tol_eq', 'res_d_max': 'tol_ineq',
                    'res_m_max': 'tol_comp'}

_library: Optional[ctypes.CDLL] = None


def library_path() -> str:
    """Path of the HPIPM shared library of the installed CasADi wheel."""
    import casadi
    return os.path.join(os.path.dirname(casadi.__file__), 'libhpipm.so')


def library() -> ctypes.CDLL:
    """HPIPM, loaded once, with the argument types of the functions used here."""
    global _library
    if _library is not None:
        return _library
    path = library_path()
    if not os.path.exists(path):
        raise OSError(f'HPIPM is not at {path} (CasADi\'s wheel ships it there); choose '
                      "another QP solver ('hpipm_conic', 'piqp', 'osqp')")
    lib = ctypes.CDLL(path)
    p, i, size = ctypes.c_void_p, ctypes.c_int, ctypes.c_size_t
    ip = ctypes.POINTER(ctypes.c_int)
    signatures = {
        'd_ocp_qp_dim_strsize': ([], size), 'd_ocp_qp_dim_memsize': ([i], size),
        'd_ocp_qp_dim_create': ([i, p, p], None),
        'd_ocp_qp_dim_set_all': ([ip, ip, ip, ip, ip, ip, p], None),
        'd_ocp_qp_strsize': ([], size), 'd_ocp_qp_memsize': ([p], size),
        'd_ocp_qp_create': ([p, p, p], None),
        'd_ocp_qp_set_all': ([p] * 27, None),
        'd_ocp_qp_sol_strsize': ([], size), 'd_ocp_qp_sol_memsize': ([p], size),
        'd_ocp_qp_sol_create': ([p, p, p], None),
        'd_ocp_qp_sol_get_all': ([p] * 12, None),
        'd_ocp_qp_sol_set_all': ([p] * 12, None),
        'd_ocp_qp_ipm_arg_strsize': ([], size), 'd_ocp_qp_ipm_arg_memsize': ([p], size),
        'd_ocp_qp_ipm_arg_create': ([p, p, p], None),
        'd_ocp_qp_ipm_arg_set_default': ([i, p], None),
        'd_ocp_qp_ipm_arg_set': ([ctypes.c_char_p, p, p], None),
        'd_ocp_qp_ipm_ws_strsize': ([], size), 'd_ocp_qp_ipm_ws_memsize': ([p, p], size),
        'd_ocp_qp_ipm_ws_create': ([p, p, p, p], None),
        'd_ocp_qp_ipm_solve': ([p, p, p, p], None),
        'd_ocp_qp_ipm_get_status': ([p, ip], None),
        'd_ocp_qp_ipm_get_iter': ([p, ip], None),
    }
    for name, (argtypes, restype) in signatures.items():
        function = getattr(lib, name)
        function.argtypes = argtypes
        function.restype = restype
    _library = lib
    return lib


def translate_options(options: Mapping) -> Tuple[str, Dict[str, float]]:
    """(mode, {field: value}) from a dictionary of HPIPM options.

    ``mode`` is one of :data:`MODES` (default ``speed_abs``); other keys are
    ``d_ocp_qp_ipm_arg_set`` fields or CasADi's names for them (:data:`CASADI_ARG_NAMES`).

    :raises ValueError: for an unknown mode or field.
    """
    mode = options.get('mode', 'speed_abs')
    if mode not in MODES:
        raise ValueError(f'unknown HPIPM mode {mode!r} (one of {", ".join(MODES)})')
    fields = {}
    for key, value in options.items():
        if key == 'mode':
            continue
        name = CASADI_ARG_NAMES.get(key, key)
        if name not in _ARG_FIELDS:
            raise ValueError(f'unknown HPIPM option {key!r}')
        fields[name] = value
    return mode, fields


@dataclass(frozen=True)
class OcpDims:
    """Stage dimensions ``k = 0..N`` and which entries of ``(u_k, x_k)`` are bounded."""

    nx: Tuple[int, ...]
    nu: Tuple[int, ...]
    ng: Tuple[int, ...]
    idxbx: Tuple[Tuple[int, ...], ...]
    """Per stage, the bounded state indices (into ``x_k``)."""
    idxbu: Tuple[Tuple[int, ...], ...]
    """Per stage, the bounded control indices (into ``u_k``)."""

    def __post_init__(self):
        lengths = {len(self.nx), len(self.nu), len(self.ng), len(self.idxbx), len(self.idxbu)}
        if len(lengths) != 1 or len(self.nx) < 2:
            raise ValueError('nx, nu, ng, idxbx, idxbu need one entry per stage 0..N, N >= 1')

    @property
    def n_stages(self) -> int:
        """N (the stages are 0..N)."""
        return len(self.nx) - 1


class _Field:
    """One per-stage field: a flat float array and an array of C pointers into it."""

    def __init__(self, sizes: Sequence[int], dtype=np.float64):
        self.sizes = tuple(int(s) for s in sizes)
        self.offsets = np.concatenate([[0], np.cumsum(self.sizes)]).astype(int)
        # One spare element keeps every pointer valid, also for stages of size 0.
        self.flat = np.zeros(int(self.offsets[-1]) + 1, dtype=dtype)
        base = self.flat.ctypes.data
        item = self.flat.itemsize
        self.pointers = (ctypes.c_void_p * len(self.sizes))(
            *(base + int(o) * item for o in self.offsets[:-1]))

    def stage(self, k: int) -> np.ndarray:
        """Stage k's values (a view)."""
        return self.flat[self.offsets[k]:self.offsets[k + 1]]


class OcpQpSolver:
    """One HPIPM OCP QP of fixed dimensions with its solver workspace, built once.

    Fill the per-stage arrays (:meth:`matrix`, :meth:`vector`: column-major matrices, views
    that stay valid) and call :meth:`solve`; the solution is in :attr:`x`, :attr:`u` and the
    bound multipliers in :attr:`lam_lb`, :attr:`lam_ub` (per stage, ``u`` bounds first).
    """

    def __init__(self, dims: OcpDims, options: Optional[Mapping] = None):
        self.dims = dims
        lib = self._lib = library()
        big_n = dims.n_stages
        nx, nu, ng = dims.nx, dims.nu, dims.ng
        nbx = [len(b) for b in dims.idxbx]
        nbu = [len(b) for b in dims.idxbu]
        nb = [a + b for a, b in zip(nbx, nbu)]
        self._keep = []      # every buffer HPIPM holds a pointer to, kept alive with self

        def c_ints(values) -> ctypes.Array:
            array = (ctypes.c_int * len(values))(*values)
            self._keep.append(array)
            return array

        def struct(kind: str, *memsize_args) -> ctypes.Array:
            """An HPIPM struct and its memory, created with ``create_args`` by the caller."""
            handle = ctypes.create_string_buffer(getattr(lib, f'd_ocp_qp{kind}_strsize')())
            memory = ctypes.create_string_buffer(
                getattr(lib, f'd_ocp_qp{kind}_memsize')(*memsize_args))
            self._keep.extend([handle, memory])
            return handle, memory

        self._dim, memory = struct('_dim', big_n)
        lib.d_ocp_qp_dim_create(big_n, self._dim, memory)
        lib.d_ocp_qp_dim_set_all(c_ints(nx), c_ints(nu), c_ints(nbx), c_ints(nbu), c_ints(ng),
                                 c_ints([0] * (big_n + 1)), self._dim)
        self._qp, memory = struct('', self._dim)
        lib.d_ocp_qp_create(self._dim, self._qp, memory)
        self._sol, memory = struct('_sol', self._dim)
        lib.d_ocp_qp_sol_create(self._dim, self._sol, memory)
        self._arg, memory = struct('_ipm_arg', self._dim)
        lib.d_ocp_qp_ipm_arg_create(self._dim, self._arg, memory)
        mode, fields = translate_options(options or {})
        lib.d_ocp_qp_ipm_arg_set_default(MODES[mode], self._arg)
        for name, value in fields.items():
            cvalue = _ARG_FIELDS[name](value)
            lib.d_ocp_qp_ipm_arg_set(name.encode(), ctypes.byref(cvalue), self._arg)
        self._ws, memory = struct('_ipm_ws', self._dim, self._arg)
        lib.d_ocp_qp_ipm_ws_create(self._dim, self._arg, self._ws, memory)

        stages = range(big_n + 1)
        nx_next = [nx[k + 1] if k < big_n else 0 for k in stages]
        self._fields: Dict[str, _Field] = {
            'A': _Field([nx_next[k] * nx[k] for k in stages]),
            'B': _Field([nx_next[k] * nu[k] for k in stages]),
            'b': _Field(nx_next),
            'Q': _Field([nx[k] ** 2 for k in stages]),
            'S': _Field([nu[k] * nx[k] for k in stages]),
            'R': _Field([nu[k] ** 2 for k in stages]),
            'q': _Field(nx), 'r': _Field(nu),
            'idxbx': _Field(nbx, np.intc), 'lbx': _Field(nbx), 'ubx': _Field(nbx),
            'idxbu': _Field(nbu, np.intc), 'lbu': _Field(nbu), 'ubu': _Field(nbu),
            'C': _Field([ng[k] * nx[k] for k in stages]),
            'D': _Field([ng[k] * nu[k] for k in stages]),
            'lg': _Field(ng), 'ug': _Field(ng),
            # slack fields: no soft constraints (ns = 0), the pointers are never read
            **{name: _Field([0] * (big_n + 1)) for name in ('Zl', 'Zu', 'zl', 'zu', 'ls', 'us')},
            'idxs': _Field([0] * (big_n + 1), np.intc),
            'idxs_rev': _Field([0] * (big_n + 1), np.intc),
            # solution
            'x': _Field(nx), 'u': _Field(nu), 'pi': _Field(nx_next),
            'lam_lb': _Field(nb), 'lam_ub': _Field(nb), 'lam_lg': _Field(ng),
            'lam_ug': _Field(ng), 'lam_ls': _Field([0] * (big_n + 1)),
            'lam_us': _Field([0] * (big_n + 1)),
        }
        for k in stages:
            self.vector('idxbx', k)[:] = dims.idxbx[k]
            self.vector('idxbu', k)[:] = dims.idxbu[k]
        f = self._fields
        self._set_all_args = [f[name].pointers for name in (
            'A', 'B', 'b', 'Q', 'S', 'R', 'q', 'r', 'idxbx', 'lbx', 'ubx', 'idxbu', 'lbu',
            'ubu', 'C', 'D', 'lg', 'ug', 'Zl', 'Zu', 'zl', 'zu', 'idxs', 'idxs_rev', 'ls',
            'us')] + [self._qp]
        solution = [f[name].pointers for name in (
            'u', 'x', 'ls', 'us', 'pi', 'lam_lb', 'lam_ub', 'lam_lg', 'lam_ug', 'lam_ls',
            'lam_us')]
        self._get_all_args = [self._sol] + solution
        self._set_guess_args = solution + [self._sol]
        self._status = ctypes.c_int(0)
        self._iterations = ctypes.c_int(0)

    def _shape(self, name: str, k):
        """(rows, cols) of stage k's matrix ``name`` (k may be an array of stages)."""
        nx, nu, ng = (np.asarray(a) for a in (self.dims.nx, self.dims.nu, self.dims.ng))
        nx_next = np.append(nx[1:], 0)
        rows, cols = {'A': (nx_next, nx), 'B': (nx_next, nu), 'Q': (nx, nx), 'S': (nu, nx),
                      'R': (nu, nu), 'C': (ng, nx), 'D': (ng, nu)}[name]
        return rows[k], cols[k]

    def matrix(self, name: str, k: int) -> np.ndarray:
        """Stage k's matrix ``name`` (A, B, Q, S, R, C, D) as a writable (rows, cols) view in
        HPIPM's column-major storage (A: nx_{k+1} x nx_k, B: nx_{k+1} x nu_k, S: nu_k x nx_k,
        C: ng_k x nx_k, D: ng_k x nu_k)."""
        rows, cols = self._shape(name, k)
        return self._fields[name].stage(k).reshape(int(cols), int(rows)).T

    def set_entries(self, name: str, stages, rows, cols, values) -> None:
        """``matrix(name, k)[row, col] = value`` for many entries at once (arrays)."""
        stages = np.asarray(stages, dtype=int)
        n_rows, n_cols = self._shape(name, stages)
        rows, cols = np.asarray(rows, dtype=int), np.asarray(cols, dtype=int)
        if np.any((rows < 0) | (rows >= n_rows) | (cols < 0) | (cols >= n_cols)):
            raise IndexError(f'an entry lies outside its stage matrix {name}')
        field = self._fields[name]
        field.flat[field.offsets[stages] + cols * n_rows + rows] = values

    def vector(self, name: str, k: Optional[int] = None) -> np.ndarray:
        """Stage k's vector ``name`` (b, q, r, lbx, ubx, lbu, ubu, lg, ug, and the solution's
        x, u, pi, lam_lb, lam_ub, lam_lg, lam_ug), a writable view; all stages one after the
        other when ``k`` is None."""
        field = self._fields[name]
        return field.flat[:-1] if k is None else field.stage(k)

    def solve(self, guess: bool = False) -> Tuple[int, int]:
        """Solve with the data in the buffers; returns (HPIPM status, iterations).

        ``guess``: start from the solution buffers' contents (x, u, and the multipliers), which
        HPIPM reads only when its ``warm_start`` option asks for it; else from its own start.
        """
        lib = self._lib
        lib.d_ocp_qp_set_all(*self._set_all_args)
        if guess:
            lib.d_ocp_qp_sol_set_all(*self._set_guess_args)
        lib.d_ocp_qp_ipm_solve(self._qp, self._sol, self._arg, self._ws)
        lib.d_ocp_qp_ipm_get_status(self._ws, ctypes.byref(self._status))
        lib.d_ocp_qp_ipm_get_iter(self._ws, ctypes.byref(self._iterations))
        lib.d_ocp_qp_sol_get_all(*self._get_all_args)
        return self._status.value, self._iterations.value
