"""A :class:`RunRecord` from the stamped messages of a run (live topics or a bag).

Row ``k`` takes the levels stamped ``t_k``, the conditions stamped ``t_k`` (TPM and level
setpoints), and the applied flows and applied flow maxima stamped ``t_{k+1}`` (the plant
publishes what it delivered, and the limits it applied, over the interval that ends at the
stamp: in real time a late plug may reach the plant a sample after the conditions). The
levels of a row are the true levels (plant-only topic) and the sensors' readings (the levels
topic) beside them; the leaks come from the disturbances stamped ``t_k``. A record of a bag
without true levels or disturbances (recorded before they existed) takes the levels topic
as the truth and no leaks. The
sample index is ``k = round(t_s / dt_s)`` and ``t_min = k dt_min``, the same floats as the
in-process simulator's, so records compare exactly.

``gaps``: a line against a PLC skips the samples the PLC's clock passed while the link was
down (tank_plant.plc_io.PlcSampler): no message of theirs ever comes. With ``gaps`` a row
that is not complete once the levels of a sample two later are in is left out of the record
(its t_min say which are missing); without, every row up to the end is waited for.

The coordinator asks whether the run is complete after every message it takes: rows settle
in order and stay settled, so the assembler keeps how many are (``_settled``) and looks only
at the rows after them. A part first seen late in the run (true levels, disturbances) makes
every row need it: the count starts again from the first row then.
"""
from __future__ import annotations

from typing import Dict, List, Optional, Sequence

from tank_sim.record import RunRecord


class RecordAssembler:
    """Collects levels, applied flows, conditions and events by sample index."""

    def __init__(self, n_tanks: int, dt_s: float, gaps: bool = False):
        self.n_tanks = n_tanks
        self.dt_s = dt_s
        self.gaps = gaps
        #: The newest sample whose levels are in (gaps: what came before it is settled).
        self._newest = -1
        #: Rows 0.._settled-1 are settled (:meth:`_row_complete`); the rows after are not known.
        self._settled = 0
        self.levels: Dict[int, List[float]] = {}
        self.applied: Dict[int, List[float]] = {}
        self.maxima: Dict[int, List[float]] = {}
        self.conditions: Dict[int, tuple] = {}
        self.true_levels: Dict[int, List[float]] = {}
        self.leaks: Dict[int, List[float]] = {}
        self.events: List[Dict] = []
        self.diagnostics: Dict[str, Dict[int, float]] = {}
        #: The alarm node's events (tank_alarms), and whether the run had an alarm node.
        self.alarm_events: List[Dict] = []
        self.alarm_system = False

    def index(self, t_s: float) -> int:
        return int(round(t_s / self.dt_s))

    def add_levels(self, t_s: float, levels: Sequence[float]) -> None:
        k = self.index(t_s)
        self.levels[k] = list(levels)
        self._newest = max(self._newest, k)

    def add_applied(self, t_s: float, flows: Sequence[float]) -> None:
        self.applied[self.index(t_s)] = list(flows)

    def add_true_levels(self, t_s: float, levels: Sequence[float]) -> None:
        if not self.true_levels:
            self._settled = 0       # every row needs them from now on
        self.true_levels[self.index(t_s)] = list(levels)

    def add_disturbances(self, t_s: float, leaks: Sequence[float]) -> None:
        if not self.leaks:
            self._settled = 0
        self.leaks[self.index(t_s)] = list(leaks)

    def add_maxima(self, t_s: float, maxima: Sequence[float]) -> None:
        self.maxima[self.index(t_s)] = list(maxima)

    def add_conditions(self, t_s: float, flow_maxima: Sequence[float], tpm_setpoint: float,
                       level_setpoints: Sequence[float]) -> None:
        self.conditions[self.index(t_s)] = (list(flow_maxima), float(tpm_setpoint),
                                            list(level_setpoints))

    def add_event(self, event: Dict) -> None:
        self.events.append(dict(event))

    def add_alarm_event(self, event: Dict) -> None:
        self.alarm_system = True
        self.alarm_events.append(dict(event))

    def add_diagnostic(self, name: str, t_s: float, value: float) -> None:
        self.diagnostics.setdefault(name, {})[self.index(t_s)] = float(value)

    def _row_parts(self, k: int):
        parts = (('levels', self.levels, k), ('conditions', self.conditions, k),
                 ('applied flows', self.applied, k + 1),
                 ('applied flow maxima', self.maxima, k + 1))
        # Needed once the run has them at all (a bag from before they existed has none).
        if self.true_levels:
            parts += (('true levels', self.true_levels, k),)
        if self.leaks:
            parts += (('disturbances', self.leaks, k),)
        return parts

    def _row_in(self, k: int) -> bool:
        return all(key in table for _name, table, key in self._row_parts(k))

    def _row_complete(self, k: int) -> bool:
        """Row k is settled: all in, or (gaps) a gap that nothing will fill any more."""
        return self._row_in(k) or (self.gaps and self._newest >= k + 2)

    def gap_samples(self, steps: int) -> List[int]:
        """The samples below ``steps`` left out of the record (gaps only)."""
        return [k for k in range(steps) if not self._row_in(k)] if self.gaps else []

    def _settled_rows(self) -> int:
        """The number of rows settled from the first (each row looked at once settled)."""
        k = self._settled
        while self._row_complete(k):
            k += 1
        self._settled = k
        return k

    def last_complete_sample(self) -> int:
        """Largest k such that rows 0..k-1 and the levels at k are all in (0 if none)."""
        k = self._settled_rows()
        return k if k in self.levels else max(k - 1, 0)

    def complete(self, steps: int) -> bool:
        return self._settled_rows() >= steps and steps in self.levels

    def missing(self, steps: int) -> str:
        for k in range(self._settled_rows(), steps):
            if self._row_complete(k):
                continue
            for name, table, key in self._row_parts(k):
                if key not in table:
                    return f'{name} of sample {key}'
        return '' if steps in self.levels else f'levels of sample {steps}'

    def build(self, structure: str, scenario: str, steps: Optional[int] = None) -> RunRecord:
        """The record of samples 0..steps-1 (default: as many as are complete)."""
        if steps is None:
            steps = self.last_complete_sample()
        dt_min = self.dt_s / 60.0
        record = RunRecord(structure, scenario, self.n_tanks, dt_min)
        for k in range(steps):
            if self.gaps and not self._row_in(k):
                continue
            _conditions_maxima, tpm, setpoints = self.conditions[k]
            record.append(k * dt_min, self.true_levels.get(k, self.levels[k]),
                          self.applied[k + 1], self.maxima[k + 1], tpm, setpoints,
                          self.levels[k], self.leaks.get(k))
        record.final_levels = list(self.true_levels.get(steps, self.levels.get(steps, [])))
        record.events = sorted(self.events, key=lambda e: (e['t_min'], e['tank']))
        record.diagnostics = {name: [values[k] for k in sorted(values) if k < steps]
                              for name, values in self.diagnostics.items()}
        if self.alarm_system:
            # The samples of the record only (the alarm node judges the final levels too).
            end_min = steps * dt_min - 1e-9
            record.alarms = sorted((e for e in self.alarm_events if e['t_min'] < end_min),
                                   key=lambda e: e['t_min'])
        return record
