"""The record of one run: what every sample saw and did, and its CSV form.

Row ``k`` of ``timeseries.csv`` describes the sample interval ``[t_k, t_k + dt)``:

=====================  =========  ===========================================================
column                 unit       meaning
=====================  =========  ===========================================================
``t_min``              min        start of the interval
``h1..hN``             m          levels at ``t_k``
``q0..qN``             kg/min     flows the plant delivered over the interval (mean)
``q0_max..qN_max``     kg/min     flow maxima in force (plugs)
``tpm_setpoint``       kg/min     throughput setpoint in force
``h1_sp..hN_sp``       m          level setpoints in force
``h1_meas..hN_meas``   m          what the level sensors read at ``t_k`` (only in a run with
                                  measurement noise: otherwise they equal ``h1..hN``)
``leak1..leakN``       kg/min     unmeasured leak out of each tank in force (only in a run
                                  with a leak)
=====================  =========  ===========================================================

``h1..hN`` and ``q*_max`` are the plant's truth; what the controllers saw are the measured
levels, the applied flows and the conditions (an unmeasured plug is in ``q*_max`` only).

Floats are written with ``repr`` so that a CSV read back is bit-for-bit the record (the
lockstep system test compares runs to 1e-9). The levels at the end of the last interval
are kept as ``final_levels`` (they go to ``metrics.json``).
"""
from __future__ import annotations

import csv
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

from tank_msgs_py import contract


def csv_header(n_tanks: int, measured: bool = False, leaks: bool = False) -> List[str]:
    """The CSV columns: the contract's fields without their units (contract.column_name).

    True levels, flows from the applied flows, maxima from the applied maxima, then the
    conditions' TPM and level setpoints; time in minutes. ``measured``: the sensors'
    readings (levels topic) follow; ``leaks``: the leaks (disturbances topic).
    """
    conditions = contract.conditions_fields(n_tanks)
    readings = contract.levels_fields(n_tanks)[1:n_tanks + 1]
    fields = (readings + contract.flows_fields(n_tanks)[1:]
              + contract.maxima_fields(n_tanks)[1:] + [conditions[2]]
              + conditions[-n_tanks:])
    header = ['t_min'] + [contract.column_name(f) for f in fields]
    if measured:
        header += [f'{contract.column_name(f)}_meas' for f in readings]
    if leaks:
        header += [contract.column_name(f)
                   for f in contract.disturbances_fields(n_tanks)[n_tanks + 2:2 * n_tanks + 2]]
    return header


@dataclass
class RunRecord:
    """Time series of one run (lists of plain floats, one entry per sample interval)."""

    structure: str
    scenario: str
    n_tanks: int
    dt_min: float
    t_min: List[float] = field(default_factory=list)
    levels: List[List[float]] = field(default_factory=list)
    flows: List[List[float]] = field(default_factory=list)
    flow_maxima: List[List[float]] = field(default_factory=list)
    tpm_setpoint: List[float] = field(default_factory=list)
    level_setpoints: List[List[float]] = field(default_factory=list)
    final_levels: List[float] = field(default_factory=list)
    #: Plant events as dicts {t_min, tank, kind}.
    events: List[Dict] = field(default_factory=list)
    #: Per-sample controller diagnostics (e.g. MPC solve time), by name.
    diagnostics: Dict[str, List[float]] = field(default_factory=dict)
    #: In-process runs only (not in the CSV): the setpoints q_0..q_N the controllers asked
    #: for, each sample's MpcResult (None while the stations drive) and the overflow of
    #: each tank over the run [kg].
    setpoints: List[List[float]] = field(default_factory=list)
    mpc_results: List[Any] = field(default_factory=list)
    #: The alarm events of the run (tank_alarms: every annunciation and state change; None:
    #: the run had no alarm system).
    alarms: Optional[List[Dict]] = None
    overflow_kg: List[float] = field(default_factory=list)
    #: Distributed runs only: the faults the start script saw (tank_sim.faults) and, per
    #: flow, the samples without a fresh setpoint (None: not known for this record).
    faults: Optional[List[Dict]] = None
    stale_setpoint_samples: Optional[List[int]] = None
    #: What the level sensors read (the controllers' levels) and the leaks in force.
    measured_levels: List[List[float]] = field(default_factory=list)
    leaks: List[List[float]] = field(default_factory=list)
    #: In-process runs only: each tank's mass lost through leaks over the run [kg].
    leaked_kg: List[float] = field(default_factory=list)
    #: Per flow, the samples whose setpoints came from two publishers (a split brain).
    conflicting_setpoint_samples: Optional[List[int]] = None

    def append(self, t_min: float, levels: Sequence[float], flows: Sequence[float],
               flow_maxima: Sequence[float], tpm_setpoint: float,
               level_setpoints: Sequence[float],
               measured_levels: Optional[Sequence[float]] = None,
               leaks: Optional[Sequence[float]] = None) -> None:
        """One row; no ``measured_levels``: the true ones, no ``leaks``: none."""
        self.t_min.append(float(t_min))
        self.levels.append(list(map(float, levels)))
        self.flows.append(list(map(float, flows)))
        self.flow_maxima.append(list(map(float, flow_maxima)))
        self.tpm_setpoint.append(float(tpm_setpoint))
        self.level_setpoints.append(list(map(float, level_setpoints)))
        self.measured_levels.append(list(map(float, (
            levels if measured_levels is None else measured_levels))))
        self.leaks.append(list(map(float, (
            [0.0] * len(levels) if leaks is None else leaks))))

    @property
    def noisy(self) -> bool:
        """Whether the sensors read anything but the true levels (the CSV keeps both)."""
        return self.measured_levels != self.levels

    @property
    def leaking(self) -> bool:
        return any(x != 0.0 for row in self.leaks for x in row)

    def __len__(self) -> int:
        return len(self.t_min)

    @property
    def disturbance_times(self) -> List[float]:
        """Sample times at which a flow maximum, the TPM or a level setpoint changed [min].

        Derived from the rows, so a record read from a CSV or a bag has them too.
        """
        times = []
        for k in range(1, len(self)):
            if (self.flow_maxima[k] != self.flow_maxima[k - 1]
                    or self.tpm_setpoint[k] != self.tpm_setpoint[k - 1]
                    or self.level_setpoints[k] != self.level_setpoints[k - 1]):
                times.append(self.t_min[k])
        return times

    def rows(self):
        """The CSV rows (the measured-level and leak columns only where they say anything)."""
        noisy, leaking = self.noisy, self.leaking
        for k in range(len(self)):
            yield ([self.t_min[k]] + self.levels[k] + self.flows[k] + self.flow_maxima[k]
                   + [self.tpm_setpoint[k]] + self.level_setpoints[k]
                   + (self.measured_levels[k] if noisy else [])
                   + (self.leaks[k] if leaking else []))

    def write_csv(self, path: Path) -> None:
        with open(path, 'w', newline='') as f:
            writer = csv.writer(f)
            writer.writerow(csv_header(self.n_tanks, self.noisy, self.leaking))
            for row in self.rows():
                writer.writerow([repr(x) for x in row])

    @classmethod
    def read_csv(cls, path: Path, structure: str = '', scenario: str = '',
                 dt_min: Optional[float] = None) -> 'RunRecord':
        with open(path, newline='') as f:
            reader = csv.reader(f)
            header = next(reader)
            n = sum(1 for name in header if re.fullmatch(r'h\d+', name))
            measured, leaks = 'h1_meas' in header, 'leak1' in header
            if n < 1 or header != csv_header(n, measured, leaks):
                raise ValueError(f'{path}: not a tank-line time series header')
            record = cls(structure, scenario, n, dt_min or 0.0)
            base = 4 * n + 4
            for row in reader:
                x = [float(v) for v in row]
                extra = x[base:]
                meas = extra[:n] if measured else None
                leak = extra[n if measured else 0:] if leaks else None
                record.append(x[0], x[1:n + 1], x[n + 1:2 * n + 2], x[2 * n + 2:3 * n + 3],
                              x[3 * n + 3], x[3 * n + 4:base], meas, leak)
        if dt_min is None and len(record) > 1:
            record.dt_min = record.t_min[1] - record.t_min[0]
        return record
