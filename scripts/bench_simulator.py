#!/usr/bin/env python3
"""Benchmark (not a test): samples per second of the in-process simulator, 3 tanks.

Runs each SRC structure on q3_plug for the default 300 min (1800 samples of 10 s) a few
times and prints the best rate. Aim: at least 20,000 samples/s for `src`.
"""
import argparse
import time

from tank_plant.model import LineParams
from tank_plant.scenario import load_scenario
from tank_msgs_py.contract import SRC_STRUCTURES
from tank_sim.closed_loop import simulate


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeats', type=int, default=5)
    parser.add_argument('--tanks', type=int, default=3)
    args = parser.parse_args()
    params = LineParams(n_tanks=args.tanks)
    scenario = load_scenario('q3_plug', params)
    for structure in SRC_STRUCTURES:
        best = 0.0
        for _ in range(args.repeats):
            start = time.perf_counter()
            record = simulate(params, structure, scenario)
            rate = len(record) / (time.perf_counter() - start)
            best = max(best, rate)
        print(f'{structure:>13}: {best:9.0f} samples/s ({args.tanks} tanks, q3_plug, '
              f'{len(record)} samples, best of {args.repeats})')


if __name__ == '__main__':
    main()
