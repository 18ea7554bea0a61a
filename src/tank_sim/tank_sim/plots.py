"""Report-style plots (figures 13-18): levels and flows against time, runs overlaid."""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use('Agg')  # files only: no display on servers and in CI
import matplotlib.pyplot as plt  # noqa: E402

from tank_sim.record import RunRecord  # noqa: E402

LINE_STYLES = ('-', '--', ':', '-.')


def plot_runs(records: Sequence[RunRecord], path: Path, title: str = '') -> None:
    """Levels (top) and flows (bottom) of one or more runs; run j uses line style j."""
    fig, (ax_h, ax_q) = plt.subplots(2, 1, figsize=(10, 7.5), sharex=True)
    colors = plt.rcParams['axes.prop_cycle'].by_key()['color']
    for j, record in enumerate(records):
        style = LINE_STYLES[j % len(LINE_STYLES)]
        label = f' ({record.structure})' if len(records) > 1 else ''
        t = record.t_min
        for i in range(record.n_tanks):
            ax_h.plot(t, [row[i] for row in record.levels], style, color=colors[i % len(colors)],
                      label=f'h{i + 1}{label}')
        for i in range(record.n_tanks + 1):
            ax_q.plot(t, [row[i] for row in record.flows], style,
                      color=colors[i % len(colors)], label=f'q{i}{label}')
    for t_event in records[0].disturbance_times if records else ():
        for ax in (ax_h, ax_q):
            ax.axvline(t_event, color='0.6', linewidth=0.8)
    ax_h.set_ylabel('level h [m]')
    ax_q.set_ylabel('flow q [kg/min]')
    ax_q.set_xlabel('time [min]')
    for ax in (ax_h, ax_q):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, ncol=2 if len(records) > 1 else 1, loc='best')
    structures = ', '.join(r.structure for r in records)
    scenario = records[0].scenario if records else ''
    fig.suptitle(title or f'{scenario}: {structures}')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
