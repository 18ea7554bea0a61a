#!/usr/bin/env python3
"""Benchmark (not a test): the distributed system's speed in lockstep and its pacing in real time.

1. Lockstep, 3 tanks, 5 processes (plant, supervisor, 3 stations), q3_plug, 300 simulated
   minutes: simulated minutes per wall second (aim: >= 900x real time, i.e. < 20 s).
2. Lockstep by line length: 3, 20 and MAX_TANKS (50) tanks, 30 simulated minutes of q3_plug
   each (the plug at 10 min), one after the other: x real time of each, and the start-up
   (every node beating and matched). The stations answer downstream first, so a sample
   takes one hop per tank, and every node's idle cost (rclpy, heartbeats) grows with N.
3. Real time at 60x over one simulated minute and more: wall time of the run against the
   simulated time / 60, from the plant's own samples (aim: within 5 %).

All are measured in one run of this script; wall times come from run_system.py's own report
of the sample loop (start-up excluded).
"""
import re
import subprocess
import sys
from pathlib import Path
import tempfile

from tank_msgs_py.param_table import MAX_TANKS

SCRIPT = Path(__file__).resolve().parent / 'run_system.py'
LINE_LENGTHS = (3, 20, MAX_TANKS)


def run(*args, startup=False):
    out = subprocess.run([sys.executable, str(SCRIPT), *args, '--no-plot'], capture_output=True,
                         text=True, check=True).stdout
    samples, wall = re.search(r'(\d+) samples in ([\d.]+) s wall', out).groups()
    if startup:
        up = re.search(r'nodes up and matched after ([\d.]+) s', out).group(1)
        return int(samples), float(wall), float(up)
    return int(samples), float(wall)


def main():
    with tempfile.TemporaryDirectory() as tmp:
        samples, wall = run('--structure', 'src_tracking', '--scenario', 'q3_plug', '--out',
                            f'{tmp}/lockstep')
        sim_min = samples * 10.0 / 60.0
        print(f'lockstep: {sim_min:g} simulated min in {wall:.2f} s wall = '
              f'{sim_min * 60.0 / wall:.0f}x real time (aim >= 900x)')
        rows = []
        for tanks in LINE_LENGTHS:
            samples, wall, up = run('--structure', 'src_tracking', '--scenario', 'q3_plug',
                                    '--tanks', str(tanks), '--duration', '30',
                                    '--out', f'{tmp}/lockstep_{tanks}', startup=True)
            rows.append(f'{tanks} tanks {samples * 10.0 / wall:.0f}x (start-up {up:.1f} s)')
        print(f'lockstep by line length, 30 simulated min each: {", ".join(rows)}')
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
