#!/usr/bin/env python3
"""In-process simulation of the tank line: one control structure (or several) on a scenario.

    scripts/simulate.py --structure src_bias --scenario q3_plug --out out/sim
    scripts/simulate.py --structure src_bias --compare src_tracking --scenario q3_plug

Writes DIR/timeseries.csv, DIR/metrics.json, DIR/alarms.json (the alarm system's events and
KPIs, tank_alarms) and DIR/plot.png (tank_sim.outputs).
"""
import argparse
import math
from pathlib import Path
import sys

from tank_msgs_py.contract import STRUCTURES
from tank_plant.model import LineParams
from tank_plant.scenario import load_scenario, ScenarioError
from tank_sim import disturbance_options
from tank_sim.closed_loop import DEFAULT_DT_MIN, DEFAULT_DURATION_MIN, simulate
from tank_sim.outputs import report_run


def structure_list(text):
    names = [s for s in text.split(',') if s]
    for name in names:
        if name not in STRUCTURES:
            raise argparse.ArgumentTypeError(
                f"unknown structure '{name}' (choose from {', '.join(STRUCTURES)})")
    return names


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--structure', required=True, choices=STRUCTURES)
    parser.add_argument('--scenario', required=True, help='scenario name or YAML path')
    parser.add_argument('--tanks', type=int, default=3, help='number of tanks N (default 3)')
    parser.add_argument('--duration', type=float, default=None,
                        help=f'minutes (default: the scenario\'s, else {DEFAULT_DURATION_MIN:g})')
    parser.add_argument('--dt', type=float, default=DEFAULT_DT_MIN * 60.0,
                        help='sample time in seconds (default 10)')
    parser.add_argument('--compare', type=structure_list, default=[],
                        help='comma-separated structures to overlay')
    parser.add_argument('--out', type=Path, default=Path('out/sim'))
    parser.add_argument('--no-plot', action='store_true')
    disturbance_options.add_arguments(parser)
    args = parser.parse_args(argv)
    if args.tanks < 1:
        parser.error('--tanks must be at least 1')
    if not (args.dt > 0 and math.isfinite(args.dt)):
        parser.error('--dt must be a positive number of seconds')
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        parser.error('--duration must be a positive number of minutes')
    params = LineParams(n_tanks=args.tanks)
    try:
        scenario = disturbance_options.apply(args, load_scenario(args.scenario, params))
    except ScenarioError as exc:
        print(f'simulate.py: {exc}', file=sys.stderr)
        return 2
    duration = args.duration or scenario.duration_min or DEFAULT_DURATION_MIN
    if disturbance_options.describe(scenario):
        print(f'{scenario.name}: {disturbance_options.describe(scenario)}')
    records = [simulate(params, s, scenario, duration, args.dt / 60.0, alarms=True)
               for s in [args.structure] + [c for c in args.compare if c != args.structure]]
    report_run(records, scenario.name, args.out, plot=not args.no_plot)
    return 0


if __name__ == '__main__':
    sys.exit(main())
