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
=====================  =========  ===========================================================

Floats are written with ``repr`` so that a CSV read back is bit-for-bit the record (the
lockstep system test compares runs to 1e-9). The levels at the end of the last interval
are kept as ``final_levels`` (they go to ``metrics.json``).
"""
from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

from tank_msgs_py import contract


def csv_header(n_tanks: int) -> List[str]:
    """The CSV columns: the contract's fields without their units (contract.column_name).

    Levels from the levels topic, flows from the applied flows, maxima from the applied
    maxima, then the conditions' TPM and level setpoints; time in minutes.
    """
    conditions = contract.conditions_fields(n_tanks)
    fields = (contract.levels_fields(n_tanks)[1:] + contract.flows_fields(n_tanks)[1:]
              + contract.maxima_fields(n_tanks)[1:] + [conditions[2]]
              + conditions[-n_tanks:])
    return ['t_min'] + [contract.column_name(f) for f in fields]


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
    overflow_kg: List[float] = field(default_factory=list)
    #: Distributed runs only: the faults the start script saw (tank_sim.faults) and, per
    #: flow, the samples without a fresh setpoint (None: not known for this record).
    faults: Optional[List[Dict]] = None
    stale_setpoint_samples: Optional[List[int]] = None

    def append(self, t_min: float, levels: Sequence[float], flows: Sequence[float],
               flow_maxima: Sequence[float], tpm_setpoint: float,
               level_setpoints: Sequence[float]) -> None:
        self.t_min.append(float(t_min))
        self.levels.append([float(h) for h in levels])
        self.flows.append([float(q) for q in flows])
        self.flow_maxima.append([float(q) for q in flow_maxima])
        self.tpm_setpoint.append(float(tpm_setpoint))
        self.level_setpoints.append([float(h) for h in level_setpoints])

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
        for k in range(len(self)):
            yield ([self.t_min[k]] + self.levels[k] + self.flows[k] + self.flow_maxima[k]
                   + [self.tpm_setpoint[k]] + self.level_setpoints[k])

    def write_csv(self, path: Path) -> None:
        with open(path, 'w', newline='') as f:
            writer = csv.writer(f)
            writer.writerow(csv_header(self.n_tanks))
            for row in self.rows():
                writer.writerow([repr(x) for x in row])

    @classmethod
    def read_csv(cls, path: Path, structure: str = '', scenario: str = '',
                 dt_min: Optional[float] = None) -> 'RunRecord':
        with open(path, newline='') as f:
            reader = csv.reader(f)
            header = next(reader)
            n = (len(header) - 3) // 4
            if header != csv_header(n):
                raise ValueError(f'{path}: not a tank-line time series header')
            record = cls(structure, scenario, n, dt_min or 0.0)
            for row in reader:
                x = [float(v) for v in row]
                record.append(x[0], x[1:n + 1], x[n + 1:2 * n + 2], x[2 * n + 2:3 * n + 3],
                              x[3 * n + 3], x[3 * n + 4:])
        if dt_min is None and len(record) > 1:
            record.dt_min = record.t_min[1] - record.t_min[0]
        return record
