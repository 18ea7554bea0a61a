#!/usr/bin/env python3
"""Benchmark (not a test): samples per second of the in-process simulator.

Runs each SRC structure on q3_plug for the default 300 min (1800 samples of 10 s) a few times
and prints the best rate. With ``--against REV`` it measures the simulator of git revision
REV side by side, in the same sitting: both trees run in child processes, alternately, round
after round (a load that comes and goes hits both), and it prints each one's best rate and
the ratio. Issue 19's bar: at least as fast as f061e4d; aim 40,000 samples/s for
``src_tracking``.

    .venv/bin/python scripts/bench_simulator.py --against f061e4d --rounds 3
"""
import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import tarfile
import tempfile
import time

ROOT = Path(__file__).resolve().parent.parent
STRUCTURES = ('pi_outlet', 'src', 'src_bias', 'src_tracking')

#: One measurement in a child process: the API both trees share (tank_sim.closed_loop).
MEASURE = '''
import json, sys, time
from tank_plant.model import LineParams
from tank_plant.scenario import load_scenario
from tank_sim.closed_loop import simulate
repeats, tanks = int(sys.argv[1]), int(sys.argv[2])
params = LineParams(n_tanks=tanks)
scenario = load_scenario('q3_plug', params)
rates = {}
for structure in sys.argv[3:]:
    best = 0.0
    for _ in range(repeats):
        start = time.perf_counter()
        record = simulate(params, structure, scenario)
        best = max(best, len(record) / (time.perf_counter() - start))
    rates[structure] = best
print(json.dumps(rates))
'''


def measure(tree: Path, repeats: int, tanks: int, structures) -> dict:
    """{structure: best samples/s} of the simulator in source tree ``tree``."""
    path = os.pathsep.join(str(p) for p in sorted((tree / 'src').iterdir()) if p.is_dir())
    env = dict(os.environ, PYTHONPATH=path)
    out = subprocess.run([sys.executable, '-c', MEASURE, str(repeats), str(tanks),
                          *structures], env=env, cwd=tree, capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout)


def export_revision(rev: str, into: Path) -> Path:
    """The source tree of git revision ``rev`` (git archive: the checkout is not touched)."""
    archive = into / 'tree.tar'
    with open(archive, 'wb') as tar:
        subprocess.run(['git', '-C', str(ROOT), 'archive', rev], stdout=tar, check=True)
    with tarfile.open(archive) as tar:
        tar.extractall(into / 'tree', filter='data')
    return into / 'tree'


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeats', type=int, default=5, help='runs per structure and round')
    parser.add_argument('--rounds', type=int, default=1,
                        help='alternations between this tree and --against')
    parser.add_argument('--tanks', type=int, default=3)
    parser.add_argument('--against', metavar='REV',
                        help='also measure git revision REV, side by side')
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix='bench_simulator_') as tmp:
        trees = {'this tree': ROOT}
        if args.against:
            trees[args.against] = export_revision(args.against, Path(tmp))
        best = {name: dict.fromkeys(STRUCTURES, 0.0) for name in trees}
        start = time.monotonic()
        for _ in range(args.rounds):
            for name, tree in trees.items():
                for structure, rate in measure(tree, args.repeats, args.tanks,
                                               STRUCTURES).items():
                    best[name][structure] = max(best[name][structure], rate)
    print(f'{args.tanks} tanks, q3_plug, 1800 samples; best of {args.repeats} runs x '
          f'{args.rounds} rounds ({time.monotonic() - start:.0f} s):')
    for structure in STRUCTURES:
        line = f'{structure:>13}: {best["this tree"][structure]:9.0f} samples/s'
        if args.against:
            old = best[args.against][structure]
            line += (f'   {args.against}: {old:9.0f} samples/s   ratio '
                     f'{best["this tree"][structure] / old:.2f}')
        print(line)


if __name__ == '__main__':
    main()
