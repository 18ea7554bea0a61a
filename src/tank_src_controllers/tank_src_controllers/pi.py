r"""PI controller with explicit state, anti-windup and external reset (tracking), and SIMC tuning.

The controller is in parallel (ideal) form, error ``e = r - y``, time in minutes:

.. math::

    u = K_c e + I, \qquad \frac{dI}{dt} = \frac{K_c}{\tau_I} e

discretised with backward Euler over the sample ``dt``: ``I_k = I_{k-1} + K_c dt/tau_I e_k``.

* **Anti-windup by conditional integration** (report section 3.3: "stopping the integral
  action"): the integral increment is taken only as far as it brings the output to its
  limit; beyond it the integrator keeps its value.
* **Tracking / external reset feedback** (:meth:`PIController.track`): the integrator is set
  so that the output for the last error equals the value actually applied downstream
  (``I = u_applied - K_c e_{k-1}``). The next update then moves from the applied value by the
  velocity-form increment ``K_c (e_k - e_{k-1}) + K_c dt/tau_I e_k``; nothing winds up.
* **Bumpless start** (:meth:`PIController.reset`): seed the output from the applied value.
* **Bumpless retune** (:meth:`PIController.retune`): new ``K_c, tau_I`` with the integrator
  re-seeded so that the last output stays, ``I = u_{k-1} - K_c^{new} e_{k-1}``; the next
  update is then ``u_k = u_{k-1} + K_c^{new} (e_k - e_{k-1}) + K_c^{new} dt/tau_I^{new} e_k``:
  no jump at the switch, only the new tuning's increments.
"""
from __future__ import annotations

import math
from typing import Optional, Tuple


def simc_integrating(k_prime: float, tau_c_min: float, theta_min: float = 0.0
                     ) -> Tuple[float, float]:
    r"""SIMC PI tuning for an integrating process ``g(s) = k' e^{-theta s} / s`` (eqs. 20-21).

    ``K_c = 1 / (k' (tau_c + theta))`` and ``tau_I = 4 (tau_c + theta)``.
    ``k_prime`` is in (unit of y)/(unit of u)/min, times in minutes. Returns ``(K_c, tau_I)``.
    """
    if k_prime == 0 or not math.isfinite(k_prime):
        raise ValueError(f'k_prime must be finite and non-zero, got {k_prime}')
    if tau_c_min + theta_min <= 0:
        raise ValueError('tau_c + theta must be positive')
    return 1.0 / (k_prime * (tau_c_min + theta_min)), 4.0 * (tau_c_min + theta_min)


def level_pi_tuning(area_m2: float, rho_kg_m3: float, tau_c_min: float = 3.0,
                    theta_min: float = 0.0) -> Tuple[float, float]:
    r"""Tuning of a tank level controller acting on the outlet (report appendix B).

    The outlet gives ``dh/dt = -q / (rho A)``, so ``k' = -1/(rho A)`` [m/(kg/min)/min] and
    SIMC gives ``K_c = -rho A / (tau_c + theta)`` [(kg/min)/m], ``tau_I = 4 (tau_c + theta)``.
    With the report's A = 55.2655 m^2 and tau_c = 3 min: K_c = -1.84e4, tau_I = 12 min.
    """
    return simc_integrating(-1.0 / (rho_kg_m3 * area_m2), tau_c_min, theta_min)


class PIController:
    """Discrete PI controller with conditional-integration anti-windup and tracking."""

    def __init__(self, kc: float, tau_i_min: float, setpoint: float,
                 output_limits: Tuple[float, float] = (-math.inf, math.inf),
                 integral: float = 0.0):
        if not (math.isfinite(kc) and math.isfinite(tau_i_min) and tau_i_min > 0):
            raise ValueError(f'need finite kc and tau_i_min > 0, got {kc}, {tau_i_min}')
        self.kc = float(kc)
        self.tau_i_min = float(tau_i_min)
        self.setpoint = float(setpoint)
        self.output_limits = output_limits
        self.integral = float(integral)
        self.last_error = 0.0
        self.last_output = self._clamp(self.kc * self.last_error + self.integral)

    @property
    def output_limits(self) -> Tuple[float, float]:
        return self._limits

    @output_limits.setter
    def output_limits(self, limits: Tuple[float, float]) -> None:
        low, high = float(limits[0]), float(limits[1])
        if low > high:
            raise ValueError(f'output limits {limits}: lower above upper')
        self._limits = (low, high)

    def _clamp(self, u: float) -> float:
        low, high = self._limits
        return high if u > high else low if u < low else u

    @property
    def components(self) -> Tuple[float, float]:
        """(P, I) terms of the last output, for telemetry."""
        return self.kc * self.last_error, self.integral

    def update(self, measurement: float, dt_min: float) -> float:
        """New output for ``measurement`` after ``dt_min`` minutes."""
        kc, error = self.kc, self.setpoint - measurement
        increment = kc * dt_min / self.tau_i_min * error
        integral = self.integral + increment
        u = kc * error + integral
        low, high = self._limits
        # Conditional integration: integrate up to the limit, never beyond it (and never
        # undo integral that was already there: only the new increment is held back).
        if u > high and increment > 0.0:
            integral = max(self.integral, high - kc * error)
            u = kc * error + integral
        elif u < low and increment < 0.0:
            integral = min(self.integral, low - kc * error)
            u = kc * error + integral
        self.integral = integral
        self.last_error = error
        # _clamp(u), with the limits at hand.
        self.last_output = u = high if u > high else low if u < low else u
        return u

    def track(self, applied_output: float) -> None:
        """External reset: make the last output equal to the value actually applied."""
        self.integral = applied_output - self.kc * self.last_error
        self.last_output = applied_output

    def retune(self, kc: float, tau_i_min: float) -> None:
        """New tuning, bumplessly: the integrator is re-seeded to keep the last output."""
        if not (math.isfinite(kc) and math.isfinite(tau_i_min) and tau_i_min > 0):
            raise ValueError(f'need finite kc and tau_i_min > 0, got {kc}, {tau_i_min}')
        self.kc = float(kc)
        self.tau_i_min = float(tau_i_min)
        self.track(self.last_output)

    def reset(self, output: float, measurement: Optional[float] = None) -> None:
        """Bumpless start from ``output`` (the applied value) at ``measurement``."""
        self.last_error = 0.0 if measurement is None else self.setpoint - measurement
        self.track(output)

    def state(self) -> dict:
        """What changes from sample to sample (the tuning is rebuilt from parameters)."""
        return {'setpoint': self.setpoint, 'output_limits': list(self._limits),
                'integral': self.integral, 'last_error': self.last_error,
                'last_output': self.last_output}

    def restore(self, state: dict) -> None:
        """Continue from :meth:`state` (a checkpoint of the same controller)."""
        self.setpoint = float(state['setpoint'])
        self.output_limits = tuple(state['output_limits'])
        self.integral = float(state['integral'])
        self.last_error = float(state['last_error'])
        self.last_output = float(state['last_output'])

    def __repr__(self) -> str:
        return (f'PIController(kc={self.kc!r}, tau_i_min={self.tau_i_min!r}, '
                f'setpoint={self.setpoint!r}, output_limits={self._limits!r}, '
                f'integral={self.integral!r})')
