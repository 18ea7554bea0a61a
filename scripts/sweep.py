#!/usr/bin/env python3
"""Benchmark (not a test): random lines and events, every structure, the worst cases.

Each run draws a line of 3 to 8 tanks and a scenario (tank_plant.scenario's event format):
1-3 plugs (``flow_max`` on a random pipe q1..qN, 2000-4000 kg/min, at a random time,
measured or ``measured: false``), sometimes a clearing of one of them, sometimes a leak
(100-400 kg/min out of a random tank), sometimes level noise (``noise_m`` 0.005-0.01 m with a
``seed``). Each structure is simulated in process and scored by tank_sim.metrics; per
structure the table gives the worst Hagglund load-disturbance count (and its run), whether
any run has a limit cycle, the worst flow swing reversals (tank_sim.metrics), max |h - h_sp|
and total variation, and the runs with an overflow or a dry tank. About 1 s per 3-tank
300-min run and structure (30 runs of the four SRC structures: about 4 min).

    python scripts/sweep.py --runs 30 --seed 1
    python scripts/sweep.py --runs 5 --structures src_tracking,mpc --duration 200
"""
from __future__ import annotations

import argparse
import random
import sys
from typing import Dict, List

from tank_plant.model import LineParams
from tank_plant.scenario import parse_scenario
from tank_sim.closed_loop import simulate
from tank_sim.metrics import compute_metrics

DEFAULT_STRUCTURES = 'pi_outlet,src,src_bias,src_tracking'


def random_scenario(rng: random.Random, n_tanks: int, duration_min: float) -> Dict:
    """A scenario dict: 1-3 plugs, maybe a clearing, a leak, noise."""
    events: List[Dict] = []
    plugs = []
    for _ in range(rng.randint(1, 3)):
        plug = {'t_min': round(rng.uniform(5.0, 0.6 * duration_min), 1), 'kind': 'flow_max',
                'target': rng.randint(1, n_tanks), 'value': round(rng.uniform(2000, 4000)),
                'measured': rng.random() < 0.5}
        plugs.append(plug)
        events.append(plug)
    if rng.random() < 0.4:
        plug = rng.choice(plugs)
        events.append({'t_min': round(rng.uniform(plug['t_min'] + 10, 0.9 * duration_min), 1),
                       'kind': 'flow_max', 'target': plug['target'], 'value': 9000,
                       'measured': plug['measured']})
    if rng.random() < 0.3:
        events.append({'t_min': round(rng.uniform(5.0, 0.8 * duration_min), 1), 'kind': 'leak',
                       'target': rng.randint(1, n_tanks), 'value': round(rng.uniform(100, 400))})
    scenario = {'name': 'sweep', 'duration_min': duration_min,
                'events': sorted(events, key=lambda e: e['t_min'])}
    if rng.random() < 0.3:
        scenario['noise_m'] = round(rng.uniform(0.005, 0.01), 4)
        scenario['seed'] = rng.randint(0, 10 ** 6)
    return scenario


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--runs', type=int, default=15, help='random runs (default 15)')
    ap.add_argument('--seed', type=int, default=1, help='random seed (default 1)')
    ap.add_argument('--structures', default=DEFAULT_STRUCTURES,
                    help=f'comma-separated (default {DEFAULT_STRUCTURES}; mpc is slow)')
    ap.add_argument('--duration', type=float, default=300.0, help='minutes per run')
    ap.add_argument('--max-tanks', type=int, default=8, help='largest line (default 8)')
    ap.add_argument('--verbose', action='store_true', help='print each run\'s scenario')
    args = ap.parse_args(argv)
    structures = [s for s in args.structures.split(',') if s]
    rng = random.Random(args.seed)
    runs = []
    for k in range(args.runs):
        n = rng.randint(3, args.max_tanks)
        runs.append((n, random_scenario(rng, n, args.duration)))
        if args.verbose:
            print(f'run {k}: N={n} {runs[-1][1]}')
    print(f'{args.runs} runs, seed {args.seed}, {args.duration:g} min')
    header = (f"{'structure':<13} {'worst LD (run)':>15} {'cycles':>6} {'swings (run)':>16} "
              f"{'max|h-hsp| m (run)':>19} {'worst TV (run)':>17} {'overflow/dry runs':>18}")
    rows = []
    for structure in structures:
        worst = {'ld': (-1, None), 'rev': (-1, None), 'dev': (-1.0, None), 'tv': (-1.0, None)}
        cycles, spills = 0, []
        for k, (n, spec) in enumerate(runs):
            params = LineParams(n_tanks=n)
            m = compute_metrics(simulate(params, structure, parse_scenario(spec, params),
                                         duration_min=args.duration))
            for key, value in (('ld', max(m['oscillation_load_disturbances'])),
                               ('rev', max(m['flow_swing_reversals'])),
                               ('dev', max(m['max_abs_level_dev_m'])),
                               ('tv', sum(m['flow_total_variation']))):
                if value > worst[key][0]:
                    worst[key] = (value, k)
            cycles += m['limit_cycle']
            if m['overflow_events'] or m['dry_events']:
                spills.append(k)
        rows.append(f"{structure:<13} {worst['ld'][0]:>9} ({worst['ld'][1]:>3}) {cycles:>6} "
                    f"{worst['rev'][0]:>10} ({worst['rev'][1]:>3}) "
                    f"{worst['dev'][0]:>13.3f} ({worst['dev'][1]:>3}) "
                    f"{worst['tv'][0]:>11.0f} ({worst['tv'][1]:>3}) "
                    f"{len(spills):>4} {spills[:6]}")
        print(rows[-1] if len(rows) > 1 else header + '\n' + rows[-1], flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
