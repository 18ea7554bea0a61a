r"""Orthogonal collocation on finite elements: the collocation matrix M of report eq. 14-15.

On one finite element, scaled to the unit interval ``0 <= t <= 1``, the state is
approximated by a polynomial of order ``K`` (report eq. 13) that passes through the
element's initial state ``x_0``:

.. math::

    x(t) = x_0 + \sum_{m=1}^{K} \frac{c_m}{m} t^m,
    \qquad
    \frac{dx}{dt}(t) = \sum_{m=1}^{K} c_m t^{m-1}.

Evaluated at the ``K`` collocation points ``t_1..t_K`` this reads ``x_k - x_0 = T c`` and
``dx/dt(t_k) = V c`` with

.. math::

    T_{km} = \frac{t_k^m}{m}, \qquad V_{km} = t_k^{m-1}, \qquad k, m = 1..K,

and eliminating the coefficients ``c`` gives report eq. 14 and 15:

.. math::

    \begin{bmatrix} x_1 \\ \vdots \\ x_K \end{bmatrix}
    = \begin{bmatrix} x_0 \\ \vdots \\ x_0 \end{bmatrix}
    + M \begin{bmatrix} dx_1/dt \\ \vdots \\ dx_K/dt \end{bmatrix},
    \qquad M = T V^{-1}.

For an element of length ``b`` (the sample time, ``b = 1/6`` min for 10 s) the right-hand
side is ``b M`` (report eq. 30). Row ``k`` of ``M`` holds the weights of the interpolatory
quadrature of ``dx/dt`` over ``[0, t_k]``; for Gauss-Radau points ``t_K = 1``, so the last row
is the Radau quadrature rule over the whole element and sums to 1.

Gauss-Radau (right) points for ``K = 3`` are ``(4 - sqrt 6)/10, (4 + sqrt 6)/10, 1``, printed
in the report (section 3.5) as 0.155051, 0.644949, 1 and returned by CasADi's
``collocation_points(3, 'radau')``. The report's eq. 31 prints the resulting M to four
decimals (:data:`REPORT_M_EQ31`).

Exactness: a polynomial of order ``K`` through ``x_0`` represents any solution whose
derivative is a polynomial of degree ``K - 1`` in time exactly. The tank model
``dh/dt = B q`` with flows constant over an element has a constant derivative, so the
collocation states equal the exact solution ``h(t_k) = h_0 + b t_k B q`` (each row of ``M``
sums to ``t_k``).
"""
from __future__ import annotations

import math
from typing import Sequence, Tuple

import casadi as ca
import numpy as np

#: The report's Gauss-Radau points on the unit interval (section 3.5), six decimals.
REPORT_RADAU_POINTS: Tuple[float, float, float] = (0.155051, 0.644949, 1.0)

#: The report's collocation matrix (eq. 31), as printed (four decimals).
REPORT_M_EQ31: Tuple[Tuple[float, ...], ...] = (
    (0.1968, -0.0655, 0.0238),
    (0.3944, 0.2921, -0.0415),
    (0.3764, 0.5125, 0.1111),
)


def radau_points(degree: int = 3) -> np.ndarray:
    """Gauss-Radau collocation points on ``(0, 1]`` from CasADi (the last point is 1)."""
    if int(degree) != degree or degree < 1:
        raise ValueError(f'degree must be a positive integer, got {degree!r}')
    return np.array(ca.collocation_points(int(degree), 'radau'), dtype=float)


def collocation_matrix(points: Sequence[float]) -> np.ndarray:
    """Matrix ``M = T V^{-1}`` of report eq. 15 for collocation points on the unit interval.

    ``points`` are the ``K`` distinct, positive points ``t_1..t_K`` (not including 0, which is
    the element's initial state). Returns the ``K x K`` array with
    ``x_k = x_0 + sum_m M[k, m] dx/dt(t_m)``.
    """
    t = np.asarray(points, dtype=float).reshape(-1)
    k = t.size
    if k < 1:
        raise ValueError('need at least one collocation point')
    if not np.all(np.isfinite(t)) or np.any(t <= 0.0):
        raise ValueError(f'collocation points must be finite and positive, got {t.tolist()}')
    if np.unique(t).size != k:
        raise ValueError(f'collocation points must be distinct, got {t.tolist()}')
    powers = np.arange(1, k + 1)
    integral = t[:, None] ** powers[None, :] / powers[None, :]   # T_km = t_k^m / m
    derivative = t[:, None] ** (powers[None, :] - 1)              # V_km = t_k^(m-1)
    # M V = T  <=>  V^T M^T = T^T: solve instead of forming the inverse.
    return np.linalg.solve(derivative.T, integral.T).T


def radau_collocation_matrix(degree: int = 3) -> np.ndarray:
    """M of eq. 15 for the Gauss-Radau points of the given degree (eq. 31 for degree 3)."""
    return collocation_matrix(radau_points(degree))


def exact_radau_points_3() -> Tuple[float, float, float]:
    """The closed form of the three Radau points: ``(4 -+ sqrt 6)/10`` and 1."""
    s6 = math.sqrt(6.0)
    return ((4.0 - s6) / 10.0, (4.0 + s6) / 10.0, 1.0)
