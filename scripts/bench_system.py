#!/usr/bin/env python3
"""Benchmark (not a test): the distributed system's speed in lockstep and its pacing in real time.

1. Lockstep, 3 tanks, 5 processes (plant, supervisor, 3 stations), q3_plug, 300 simulated
   minutes: simulated minutes per wall second (aim: >= 900x real time, i.e. < 20 s).
2. Real time at 60x over one simulated minute and more: wall time of the run against the
   simulated time / 60, from the plant's own samples (aim: within 5 %).

Both are measured in one run of this script; wall times come from run_system.py's own report
of the sample loop (start-up excluded).
"""
import re
import subprocess
import sys
from pathlib import Path
import tempfile

SCRIPT = Path(__file__).resolve().parent / 'run_system.py'


def run(*args):
    out = subprocess.run([sys.executable, str(SCRIPT), *args, '--no-plot'], capture_output=True,
                         text=True, check=True).stdout
    samples, wall = re.search(r'(\d+) samples in ([\d.]+) s wall', out).groups()
    return int(samples), float(wall)


def main():
    with tempfile.TemporaryDirectory() as tmp:
        samples, wall = run('--structure', 'src_tracking', '--scenario', 'q3_plug', '--out',
                            f'{tmp}/lockstep')
        sim_min = samples * 10.0 / 60.0
        print(f'lockstep: {sim_min:g} simulated min in {wall:.2f} s wall = '
              f'{sim_min * 60.0 / wall:.0f}x real time (aim >= 900x)')
        duration = 2.0
        samples, wall = run('--structure', 'src_tracking', '--scenario', 'q3_plug',
                            '--realtime', '--speed', '60', '--duration', str(duration),
                            '--out', f'{tmp}/realtime')
        expected = duration * 60.0 / 60.0
        print(f'realtime x60: {duration:g} simulated min in {wall:.3f} s wall, expected '
              f'{expected:.3f} s: pacing error {100.0 * (wall - expected) / expected:+.1f} % '
              f'(aim within 5 %; includes the wait for the first sample)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
