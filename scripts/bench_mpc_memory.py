#!/usr/bin/env python3
"""Benchmark (not a test): the MPC node's memory over a 24-hour simulated run.

Runs the distributed system with the MPC (QP) in lockstep on q3_plug for 1440 simulated
minutes (8640 samples) and prints the node's resident memory at the start and every 1000
samples, from its own log (tank_mpc.mpc_node logs RSS from /proc/self/statm).
"""
import argparse
from pathlib import Path
import re
import subprocess
import sys
import tempfile


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--duration', type=float, default=1440.0, help='simulated minutes')
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([sys.executable, str(Path(__file__).parent / 'run_system.py'),
                        '--structure', 'mpc', '--scenario', 'q3_plug', '--duration',
                        str(args.duration), '--out', tmp, '--no-plot'], check=True)
        log = (Path(tmp) / 'logs' / 'mpc_mpc.log').read_text()
    start = re.search(r'RSS (\d+) MB', log).group(1)
    print(f'MPC node RSS at start: {start} MB')
    for samples, rss in re.findall(r'(\d+) samples, RSS (\d+) MB', log):
        print(f'  after {samples:>5} samples: {rss} MB')
    return 0


if __name__ == '__main__':
    sys.exit(main())
