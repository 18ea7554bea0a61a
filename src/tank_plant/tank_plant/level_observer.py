r"""What a controller makes of a tank's level reading: an estimate, and a verdict on the sensor.

Pure Python (no rclpy, no numpy): a station runs one :class:`TankObserver` for its tank, the
MPC one :class:`ReadingMonitor` per tank beside its own Kalman filter (tank_mpc.estimator).

1. The estimate: a Kalman filter on the tank's mass balance
-----------------------------------------------------------
A station knows its tank's inflow and outflow (the valve feedback: the flows delivered over
the last sample), so the level can be predicted as the plant integrates it (eq. 23), with an
unmeasured outflow ``d`` [kg/min] (a leak is positive; model error of either sign):

.. math::

    h_{k+1} = h_k + (q_{in} - q_{out} - d_k)\,g, \qquad d_{k+1} = d_k + w_k, \qquad
    y_k = h_k + v_k, \qquad g = \frac{dt}{\rho A},

with ``w ~ N(0, sigma_d^2)`` (``disturbance_noise_kg_min``, per sample) and
``v ~ N(0, sigma_v^2)`` (``noise_m``). The Kalman filter is the minimum-variance estimator of
``(h, d)`` for that model (Kalman 1960; the same model as the MPC's estimator,
tank_mpc.estimator, for one tank). Its gain follows from the two standard deviations alone,
which is the tuning rule: ``sigma_v`` is the transmitter's noise (from its data sheet, or
the spread of its readings at rest), ``sigma_d`` how fast an unmeasured outflow may change.
The filter removes noise without the lag of a PV filter, because the flows are known (the
prediction carries the level between readings); the innovation ``y - h^-`` corrects it with
the steady-state gain ``K_h`` (0.019 for the defaults, ``sigma_v`` = 0.01 m,
``sigma_d`` = 0.5 kg/min, dt = 10 s, A = 50.27 m^2: the estimate passes
``K_h / (2 - K_h)``-ish of the noise variance, see the tests for the exact figure), and ``d``
makes it offset-free under a leak (a constant ``d`` needs a zero mean innovation).
On a line the model matches (no leak, no noise, the plant's area) the innovation is exactly 0
and the estimate is the reading bit for bit.

2. The verdict: is the reading usable?
--------------------------------------
DCS practice for a process value with a status: the loop stops trusting a bad reading, holds
or estimates, reports it, and returns bumplessly once the reading is good again. Each sample
the reading gets one of the modes of contract.SENSOR_MODES (what the monitor concludes, not
what the plant did):

* ``lost``: no reading (NaN: a bad quality on the levels topic), at once;
* ``stuck`` or ``spike``: the reading is physically impossible. A level cannot move faster
  than the largest net flow allows: ``q_max dt / (rho A)`` = 0.03 m per 10 s sample here,
  whatever is unmeasured. A reading further than that, plus ``gate_sigmas`` standard
  deviations of the innovation (``sqrt(P^- + sigma_v^2)``), from the prediction is rejected
  at once. It is called ``stuck`` when it sits at the end of the sensor's range (a
  transmitter failed at 4 or 20 mA reads 0 m or the top) or repeats the rejected reading
  before it exactly, else ``spike``;
* ``frozen``: the reading repeats itself exactly while the mass balance says the level moved:
  the predicted changes since the reading last changed add up to more than
  ``frozen_threshold_m``. Detected after ``frozen_threshold_m / |dh/dt|`` of level movement
  (e.g. 0.02 m at 0.005 m per sample: 4 samples); a frozen reading at a true standstill is
  harmless and not detected. Not at the ends of the range, where a full or empty tank's
  level really stands still while the flows say otherwise;
* ``ok``: none of these.

A rejected reading does not update the estimate: the filter predicts from the flows alone
(its variance grows), and the controller uses the estimate. The reading is taken again when
it is back within the gate around the estimate (which widens with the estimate's variance)
and, for a frozen one, once it changes: the estimate has followed the tank meanwhile, so the
return is bumpless. An estimate that drifted further than its own variance admits (an
unmeasured outflow that changed during a long outage) keeps the reading out: that is the
limit of any validation by model, and it is reported as the mode.
"""
from __future__ import annotations

import math
from typing import NamedTuple, Optional, Sequence

from tank_msgs_py import records
from tank_msgs_py.contract import SENSOR_FROZEN, SENSOR_LOST, SENSOR_OK, SENSOR_SPIKE, \
    SENSOR_STUCK

#: Defaults of the estimate's tuning (module docstring, section 1).
NOISE_M = 0.01
DISTURBANCE_NOISE_KG_MIN = 0.2
#: Standard deviation of the unmeasured outflow when the filter starts [kg/min].
INITIAL_DISTURBANCE_STD_KG_MIN = 10.0
#: Defaults of the verdict (module docstring, section 2).
GATE_SIGMAS = 4.0
FROZEN_THRESHOLD_M = 0.02
#: Readings closer than this to an end of the range are at that end [m].
RANGE_END_TOLERANCE_M = 1e-9


def fault_report(modes: Sequence[str], tanks: Sequence[int]) -> str:
    """The diagnostic text naming each tank whose reading is not ok ('' if none), e.g.
    ``'transmitter of tank 2: stuck (control on the estimate)'``."""
    bad = [f'tank {i}: {m}' for i, m in zip(tanks, modes) if m != SENSOR_OK]
    if not bad:
        return ''
    return (f'transmitter{"s" if len(bad) > 1 else ""} of ' + ', '.join(bad)
            + ' (control on the estimate)')


class Verdict(NamedTuple):
    """What the monitor concludes of one reading."""

    mode: str          # contract.SENSOR_MODES
    trusted: bool      # use the reading to correct the estimate (and, if asked, as the PV)


#: The verdicts (immutable: one of each, not one per sample).
_TRUSTED = Verdict(SENSOR_OK, True)
_REJECTED = {mode: Verdict(mode, False)
             for mode in (SENSOR_LOST, SENSOR_FROZEN, SENSOR_STUCK, SENSOR_SPIKE)}


class ReadingMonitor:
    """The verdict on one tank's readings (module docstring, section 2)."""

    def __init__(self, height_m: float, max_step_m: float, gate_sigmas: float = GATE_SIGMAS,
                 frozen_threshold_m: float = FROZEN_THRESHOLD_M):
        if not (max_step_m > 0 and gate_sigmas > 0 and frozen_threshold_m > 0):
            raise ValueError('the monitor needs a positive step bound, gate and threshold')
        self.height_m = float(height_m)
        self.max_step_m = float(max_step_m)
        self.gate_sigmas = float(gate_sigmas)
        self.frozen_threshold_m = float(frozen_threshold_m)
        self.reset()

    def reset(self) -> None:
        """Forget the readings seen: the next one is judged afresh."""
        self.mode = SENSOR_OK
        self._last_reading = math.nan
        #: Predicted level change since the reading last changed [m].
        self._residual_m = 0.0

    def judge(self, reading_m: float, predicted_m: float, predicted_change_m: float,
              innovation_std_m: float) -> Verdict:
        """The verdict on ``reading_m`` against the prediction ``predicted_m`` [m].

        ``predicted_change_m`` is how much the prediction moved the level over the sample,
        ``innovation_std_m`` the innovation's standard deviation ``sqrt(P^- + sigma_v^2)``.
        """
        if math.isnan(reading_m):
            self.mode = SENSOR_LOST
            return _REJECTED[SENSOR_LOST]
        repeated = reading_m == self._last_reading
        self._residual_m = residual = self._residual_m + predicted_change_m if repeated else 0.0
        self._last_reading = reading_m
        mode = self.mode
        if mode == SENSOR_FROZEN and repeated:
            return _REJECTED[SENSOR_FROZEN]
        if abs(reading_m - predicted_m) > self.max_step_m + self.gate_sigmas * innovation_std_m:
            rejected = mode in (SENSOR_STUCK, SENSOR_SPIKE)
            self.mode = (SENSOR_STUCK if self._at_end(reading_m) or (repeated and rejected)
                         else SENSOR_SPIKE)
            return _REJECTED[self.mode]
        if repeated and abs(residual) > self.frozen_threshold_m and not self._at_end(reading_m):
            self.mode = SENSOR_FROZEN
            return _REJECTED[SENSOR_FROZEN]
        self.mode = SENSOR_OK
        return _TRUSTED

    def _at_end(self, reading_m: float) -> bool:
        """Whether the reading sits at an end of the sensor's range."""
        return (reading_m <= RANGE_END_TOLERANCE_M
                or reading_m >= self.height_m - RANGE_END_TOLERANCE_M)

    def state(self) -> dict:
        return {'mode': self.mode,
                'last_reading_m': None if math.isnan(self._last_reading) else
                self._last_reading, 'residual_m': self._residual_m}

    def restore(self, state: dict) -> None:
        self.mode = str(state['mode'])
        last = state['last_reading_m']
        self._last_reading = math.nan if last is None else float(last)
        self._residual_m = float(state['residual_m'])


class Observation(NamedTuple):
    """The observer's output at one sample."""

    level_m: float             # h^: the estimated level [m]
    disturbance_kg_min: float  # d^: the estimated unmeasured outflow [kg/min]
    mode: str                  # the reading's verdict (contract.SENSOR_MODES)
    trusted: bool              # the reading was used
    innovation_m: float        # y - h^- [m] (NaN without a reading, 0 at the start)


class TankObserver:
    """One tank's level and unmeasured-outflow estimate with the verdict on its readings."""

    def __init__(self, area_m2: float, rho_kg_m3: float, height_m: float, dt_min: float,
                 q_max_kg_min: float, noise_m: float = NOISE_M,
                 disturbance_noise_kg_min: float = DISTURBANCE_NOISE_KG_MIN,
                 gate_sigmas: float = GATE_SIGMAS,
                 frozen_threshold_m: float = FROZEN_THRESHOLD_M):
        if not (area_m2 > 0 and rho_kg_m3 > 0 and height_m > 0 and dt_min > 0):
            raise ValueError('the observer needs a positive area, density, height and dt')
        #: Level change per kg/min over one sample [m/(kg/min)].
        self.g = dt_min / (rho_kg_m3 * area_m2)
        self.height_m = float(height_m)
        self.monitor = ReadingMonitor(height_m, q_max_kg_min * self.g, gate_sigmas,
                                      frozen_threshold_m)
        self.retune(noise_m, disturbance_noise_kg_min)
        self.reset()

    def retune(self, noise_m: float, disturbance_noise_kg_min: float) -> None:
        """New noise model: the gain changes from the next sample, the estimate stays."""
        if not (math.isfinite(noise_m) and noise_m > 0
                and math.isfinite(disturbance_noise_kg_min) and disturbance_noise_kg_min >= 0):
            raise ValueError(f'need noise_m > 0 and disturbance_noise_kg_min >= 0, got '
                             f'{noise_m}, {disturbance_noise_kg_min}')
        self.noise_m = float(noise_m)
        self.disturbance_noise_kg_min = float(disturbance_noise_kg_min)
        #: Their variances, sigma_v^2 [m^2] and sigma_d^2 [(kg/min)^2].
        self._r = self.noise_m ** 2
        self._q_d = self.disturbance_noise_kg_min ** 2

    def reset(self) -> None:
        """Forget the estimate: the next reading starts it."""
        self.h: Optional[float] = None
        self.d = 0.0
        self.p = (0.0, 0.0, 0.0)   # P = [[p11, p12], [p12, p22]]
        self.monitor.reset()

    def update(self, reading_m: float, inflow_kg_min: float, outflow_kg_min: float,
               prior_m: float) -> Observation:
        """Sample k: predict with the flows delivered over the last sample, judge and correct.

        ``prior_m`` is where the estimate starts when it has never had a reading (the level
        setpoint: the controller then holds its valves until a reading comes).
        """
        r = self._r
        if self.h is None:
            # Start from the reading, or from the prior with the whole range as its spread.
            start = not math.isnan(reading_m)
            self.h = reading_m if start else float(prior_m)
            self.d = 0.0
            self.p = (r if start else (self.height_m / 2.0) ** 2, 0.0,
                      INITIAL_DISTURBANCE_STD_KG_MIN ** 2)
            verdict = self.monitor.judge(reading_m, self.h, 0.0, math.sqrt(self.p[0] + r))
            return Observation(self.h, self.d, verdict.mode, start,
                               0.0 if start else math.nan)
        g, h, d, top = self.g, self.h, self.d, self.height_m
        # min(max(h^-, 0), top), written out (a builtin call costs several comparisons).
        h_pred = h + (inflow_kg_min - outflow_kg_min - d) * g
        if 0.0 > h_pred:
            h_pred = 0.0
        if top < h_pred:
            h_pred = top
        p11, p12, p22 = self.p
        a = p11 - 2.0 * g * p12 + g * g * p22
        b = p12 - g * p22
        c = p22 + self._q_d
        s = a + r
        mode, trusted = self.monitor.judge(reading_m, h_pred, h_pred - h, math.sqrt(s))
        innovation = reading_m - h_pred
        if trusted:
            k_h, k_d = a / s, b / s
            h = h_pred + k_h * innovation   # min(max(h, 0), top)
            if 0.0 > h:
                h = 0.0
            if top < h:
                h = top
            self.h = h
            self.d = d = d + k_d * innovation
            self.p = ((1.0 - k_h) * a, (1.0 - k_h) * b, c - k_d * b)
        else:
            self.h = h = h_pred
            self.p = (a, b, c)
        # Every field in order (tank_msgs_py.records: no generated __new__ per sample).
        return records.from_fields(Observation, (h, d, mode, trusted, innovation))

    def state(self) -> dict:
        return {'h': self.h, 'd': self.d, 'p': list(self.p), 'monitor': self.monitor.state()}

    def restore(self, state: dict) -> None:
        self.h = None if state['h'] is None else float(state['h'])
        self.d = float(state['d'])
        self.p = tuple(float(x) for x in state['p'])
        self.monitor.restore(state['monitor'])
