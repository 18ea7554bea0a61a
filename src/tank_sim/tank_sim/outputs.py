"""The outputs of a run directory, the same for the simulator, the system and bag analysis.

``DIR/timeseries.csv`` (the first run), ``DIR/timeseries_<structure>.csv`` (each further
run), ``DIR/metrics.json`` (one object per structure), ``DIR/plot.png`` (all overlaid) and,
for a run with its alarm system, ``DIR/alarms.json`` (``DIR/alarms_<structure>.json``:
tank_alarms.kpi.alarms_report, the structure named in it).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Dict, List, Sequence

from tank_alarms.kpi import alarms_report
from tank_sim.metrics import compute_metrics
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
        if record.alarms is not None:
            report = dict(structure=str(record.structure),
                          **alarms_report(record.alarms, len(record) * record.dt_min))
            name = 'alarms.json' if j == 0 else f'alarms_{record.structure}.json'
            (out_dir / name).write_text(json.dumps(report, indent=2) + '\n')
    (out_dir / 'metrics.json').write_text(json.dumps(metrics, indent=2) + '\n')
    if plot:
        # Imported here: matplotlib took 2.0-2.8 s to import on this project's machine,
        # which every run with --no-plot (the tests, the benchmarks) would pay for nothing.
        from tank_sim.plots import plot_runs
        plot_runs(records, out_dir / 'plot.png')
    return metrics


def report_run(records: Sequence[RunRecord], scenario_name: str, out_dir: Path,
               plot: bool = True) -> None:
    """Write the outputs of ``records`` into ``out_dir`` and print the summary (the end of
    simulate.py, run_system.py and analyze_bag.py)."""
    metrics = write_outputs(records, out_dir, plot=plot)
    print('\n'.join(summary_lines(scenario_name, metrics, out_dir, plot, records)))


def summary_lines(scenario_name: str, metrics: Dict[str, Dict], out_dir: Path,
                  plot: bool = True, records: Sequence[RunRecord] = ()) -> List[str]:
    """What a run prints at its end: each structure's key metrics (and, of ``records`` with
    an alarm system, its alarms), and what was written."""
    lines = []
    alarms = {str(r.structure): r for r in records if r.alarms is not None}
    for name, m in metrics.items():
        dev = ', '.join(f'{d:.4f}' for d in m['max_abs_level_dev_m'])
        lines.append(f"{scenario_name:>18} {name:>13}: TPM moves after "
                     f"{m['tpm_response_min']} min, max |h - h_s| = [{dev}] m, throughput loss "
                     f"{m['throughput_loss_kg']:.0f} kg, overflows {len(m['overflow_events'])}")
        if name in alarms:
            record = alarms[name]
            report = alarms_report(record.alarms, len(record) * record.dt_min)
            verdict = '; '.join(report['guideline']) or 'within the guideline'
            count = report['annunciations']
            lines.append(f"{'':>32}alarms: {count} annunciation{'' if count == 1 else 's'}, "
                         f"peak {report['per_10min_peak']} per 10 min: {verdict}")
    written = 'timeseries.csv, metrics.json' + (', alarms.json' if alarms else '') + (
        ', plot.png' if plot else '')
    return lines + [f'wrote {written} in {out_dir}']
