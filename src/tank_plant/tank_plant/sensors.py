r"""Level transmitters and their faults: what the plant's sensors read (pure, no rclpy).

A transmitter reads the tank's level (with the measurement noise of
:class:`tank_plant.model.LevelNoise`) unless a fault is in force. The faults are scenario
disturbances of the plant (``{t_min, kind: sensor, target: TANK, mode: MODE, value: m}``),
never told to the controllers: they must find them in the readings.

==========  ===================================================  =========================
mode        the reading                                          what the transmitter says
==========  ===================================================  =========================
``ok``      the level (with noise)                               good
``lost``    none: NaN (REP 117's value for an erroneous reading) bad
``frozen``  the last reading before the fault, held              good (it does not know)
``stuck``   ``value`` m, e.g. 0 m or the top for a transmitter   good (it does not know)
            failed at 4 or 20 mA
``spike``   one sample off by ``value`` m, then the level again  good (it does not know)
==========  ===================================================  =========================

Only a lost reading carries its own bad status (``contract.READING_BAD``); the other faults
look like good readings and are found by physics (tank_plant.level_observer). Readings stay
in the sensor's range ``0..H`` (a stuck or spiking value is clipped to it).

Timing: a fault is a disturbance stamped ``t_k`` and, like a plug or a leak, acts over
``[t_k, t_k + dt)``, so the first reading it changes is that of sample ``k + 1`` (the reading
of sample ``k`` was taken before the disturbance arrived, in the plant node as in the
in-process simulator). Readings are a pure function of the sample index and the state kept
here (the sample a fault was first read at, the reading a frozen sensor holds), so reading
the same sample twice (a restarted plant publishing it again) gives the same values.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import List, Optional, Sequence, Tuple

from tank_msgs_py.contract import SENSOR_FROZEN, SENSOR_LOST, SENSOR_MODES, SENSOR_OK, \
    SENSOR_SPIKE, SENSOR_STUCK


@dataclass(frozen=True)
class SensorFault:
    """A transmitter's fault: ``mode`` (contract.SENSOR_MODES) and ``value_m`` [m] for
    ``stuck`` (the reading) and ``spike`` (the offset of one reading); 0 otherwise."""

    mode: str = SENSOR_OK
    value_m: float = 0.0

    def __post_init__(self):
        if self.mode not in SENSOR_MODES:
            raise ValueError(f"unknown sensor mode '{self.mode}', expected one of "
                             f"{', '.join(SENSOR_MODES)}")
        if not math.isfinite(self.value_m):
            raise ValueError(f'sensor fault value must be finite, got {self.value_m}')

    @property
    def code(self) -> int:
        """The mode's code on the disturbances topic (its index in SENSOR_MODES)."""
        return SENSOR_MODES.index(self.mode)

    @classmethod
    def from_code(cls, code: int, value_m: float) -> 'SensorFault':
        return cls(SENSOR_MODES[code], float(value_m))


NO_FAULT = SensorFault()


class Transmitters:
    """The level transmitters of a line, each with the fault in force (module docstring)."""

    def __init__(self, heights_m: Sequence[float]):
        self.heights_m = tuple(float(h) for h in heights_m)
        n = len(self.heights_m)
        self.faults: List[SensorFault] = [NO_FAULT] * n
        #: Sample at which each tank's fault was first read (None: not read yet).
        self._onset_k: List[Optional[int]] = [None] * n
        #: What a frozen transmitter holds: the reading before its fault.
        self._held_m: List[float] = [math.nan] * n
        #: The last reading and its sample (for a freeze to hold).
        self._last: List[Tuple[int, float]] = [(-1, math.nan)] * n
        self._no_faults = [NO_FAULT] * n

    def set_faults(self, faults: Sequence[SensorFault]) -> None:
        """The faults in force from the next reading on; a changed fault starts anew."""
        if len(faults) != len(self.faults):
            raise ValueError(f'need {len(self.faults)} sensor faults, got {len(faults)}')
        for i, fault in enumerate(faults):
            if fault != self.faults[i]:
                self.faults[i] = fault
                self._onset_k[i] = None

    def read(self, levels_m: Sequence[float], k: int) -> List[float]:
        """The readings of sample ``k`` [m] (NaN: lost) of the (noisy) levels ``levels_m``."""
        if self.faults == self._no_faults:
            # Every transmitter healthy (most samples): each reads its level.
            out = list(levels_m)
            self._last = [(k, h) if k >= last[0] else last for h, last in zip(out, self._last)]
            return out
        out = []
        for i, (h, fault, top) in enumerate(zip(levels_m, self.faults, self.heights_m)):
            if fault.mode != SENSOR_OK and self._onset_k[i] is None:
                self._onset_k[i] = k
                last_k, last_m = self._last[i]
                self._held_m[i] = last_m if last_k < k else h
            reading = self._reading(i, h, fault, top, k)
            if k >= self._last[i][0]:
                self._last[i] = (k, reading)
            out.append(reading)
        return out

    def _reading(self, i: int, h: float, fault: SensorFault, top: float, k: int) -> float:
        mode = fault.mode
        if mode == SENSOR_LOST:
            return math.nan
        if mode == SENSOR_FROZEN:
            held = self._held_m[i]
            return h if math.isnan(held) else held
        if mode == SENSOR_STUCK:
            return min(max(fault.value_m, 0.0), top)
        if mode == SENSOR_SPIKE and self._onset_k[i] == k:
            return min(max(h + fault.value_m, 0.0), top)
        return h

    def state(self) -> dict:
        """A checkpoint (plain data; NaN as None)."""
        return {'faults': [[f.mode, f.value_m] for f in self.faults],
                'onset_k': list(self._onset_k),
                'held_m': [None if math.isnan(x) else x for x in self._held_m],
                'last': [[k, None if math.isnan(x) else x] for k, x in self._last]}

    def restore(self, state: dict) -> None:
        n = len(self.faults)
        if len(state['faults']) != n:
            raise ValueError(f'saved transmitters of another line (not {n} tanks)')
        self.faults = [SensorFault(str(m), float(v)) for m, v in state['faults']]
        self._onset_k = [None if k is None else int(k) for k in state['onset_k']]
        self._held_m = [math.nan if x is None else float(x) for x in state['held_m']]
        self._last = [(int(k), math.nan if x is None else float(x)) for k, x in state['last']]
