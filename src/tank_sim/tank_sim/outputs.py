"""The outputs of a run directory, the same for the simulator, the system and bag analysis.

``DIR/timeseries.csv`` (the first run), ``DIR/timeseries_<structure>.csv`` (each further
run), ``DIR/metrics.json`` (one object per structure) and ``DIR/plot.png`` (all overlaid).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Dict, Sequence

from tank_sim.metrics import compute_metrics
from tank_sim.plots import plot_runs
from tank_sim.record import RunRecord


def write_outputs(records: Sequence[RunRecord], out_dir: Path, plot: bool = True
                  ) -> Dict[str, Dict]:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    metrics = {}
    for j, record in enumerate(records):
        name = 'timeseries.csv' if j == 0 else f'timeseries_{record.structure}.csv'
        record.write_csv(out_dir / name)
        metrics[record.structure] = compute_metrics(record)
        if record.stale_setpoint_samples is not None:
            metrics[record.structure]['stale_setpoint_samples'] = record.stale_setpoint_samples
        if record.conflicting_setpoint_samples is not None:
            metrics[record.structure]['conflicting_setpoint_samples'] = \
                record.conflicting_setpoint_samples
        if record.faults is not None:
            metrics[record.structure]['faults'] = record.faults
    (out_dir / 'metrics.json').write_text(json.dumps(metrics, indent=2) + '\n')
    if plot:
        plot_runs(records, out_dir / 'plot.png')
    return metrics
