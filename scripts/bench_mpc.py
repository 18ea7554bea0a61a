#!/usr/bin/env python3
"""Benchmark the two MPC formulations in one process on the report's q3 plug case.

Closed loop with the plant model (tank_plant.model.TankLine): levels 4 m, flows 4500 kg/min,
the maximum of q3 lowered 4500 -> 3500 kg/min at t = 10 min, 120 simulated minutes, 10 s
samples (720 solves per formulation). The closed loops run side by side, in turns of 30
samples each: long enough for warm caches (one sample of each in turn would charge the QP
for the cache IPOPT evicted: 3.3 instead of 2.6 ms), short enough that a change in the
machine's load hits all of them alike. Prints the per-sample
solve time of each (median, p95, max over the warm samples; the first, cold solve
separately), the ratio of the medians, and how closely the closed loops agree.

    python scripts/bench_mpc.py                      # IPOPT collocation vs the chosen QP
    python scripts/bench_mpc.py --qp-solvers hpipm,piqp --minutes 40

A benchmark, not a test: the numbers depend on the machine and its load.
"""
from __future__ import annotations

import argparse
import ast
import statistics
import sys
import time
from typing import Dict, List

import numpy as np

from tank_mpc import LineMpc, MpcSettings
from tank_plant.model import LineParams, TankLine

PLUG_FLOW = 3
PLUG_MAX_KG_MIN = 3500.0
PLUG_T_MIN = 10.0
IPOPT = 'ipopt (collocation)'
BLOCK = 30


class Loop:
    """One closed loop: an MPC, its own plant, and what it measured."""

    def __init__(self, name: str, settings: MpcSettings, params: LineParams):
        self.name = name
        self.params = params
        start = time.perf_counter()
        self.mpc = LineMpc(params, settings)
        self.build_s = time.perf_counter() - start
        self.plant = TankLine(params)
        self.prev = params.nominal_flows()
        self.times: List[float] = []
        self.iterations: List[int] = []
        self.failures = 0
        self.levels: List[List[float]] = []
        self.flows: List[List[float]] = []

    def sample(self, plug: bool) -> None:
        p = self.params
        if plug:
            self.plant.set_flow_maximum(PLUG_FLOW, PLUG_MAX_KG_MIN)
        self.levels.append(list(self.plant.levels_m))
        result = self.mpc.step(self.plant.levels_m, self.prev, self.plant.flow_maxima_kg_min,
                               p.q_nominal_kg_min, p.nominal_levels())
        self.times.append(result.solve_time_s)
        self.iterations.append(result.iterations)
        self.failures += not result.success
        self.prev = self.plant.step(result.flows_kg_min, self.mpc.settings.dt_min)\
            .applied_flows_kg_min
        self.flows.append(result.flows_kg_min)

    def summary(self) -> str:
        warm = np.array(self.times[1:]) * 1e3
        its = self.iterations[1:]
        return (f'{self.name:<20} build {self.build_s:5.2f} s  cold {self.times[0] * 1e3:6.1f} ms'
                f'  median {np.median(warm):6.2f} ms  p95 {np.percentile(warm, 95):6.2f} ms'
                f'  max {warm.max():6.2f} ms  iterations median {statistics.median(its):.0f}'
                f' max {max(its)}  failed solves {self.failures}')


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--minutes', type=float, default=120.0, help='simulated minutes')
    parser.add_argument('--qp-solvers', default='hpipm',
                        help='comma-separated QP solvers (hpipm, piqp, osqp)')
    parser.add_argument('--no-ipopt', action='store_true', help='skip the IPOPT formulation')
    parser.add_argument('--tanks', type=int, default=3, help='number of tanks')
    parser.add_argument('--ipopt-options', default='',
                        help="extra IPOPT options, e.g. \"{'ipopt.mu_init': 0.1}\"")
    args = parser.parse_args(argv)
    params = LineParams(n_tanks=args.tanks)
    loops: Dict[str, Loop] = {}
    if not args.no_ipopt:
        extra = ast.literal_eval(args.ipopt_options) if args.ipopt_options else {}
        loops[IPOPT] = Loop(IPOPT, MpcSettings(formulation='ipopt', time_budget_s=60.0,
                                               solver_options=extra), params)
    for solver in [s.strip() for s in args.qp_solvers.split(',') if s.strip()]:
        loops[f'qp {solver}'] = Loop(f'qp {solver}', MpcSettings(formulation='qp', solver=solver,
                                                                 time_budget_s=60.0), params)
    dt = MpcSettings().dt_min
    n_samples = int(round(args.minutes / dt))
    # Blocks of samples in turn: each solver runs BLOCK samples in a row (its caches warm,
    # as in the MPC node), and load changes of the machine still hit all of them alike.
    for start in range(0, n_samples, BLOCK):
        for loop in loops.values():
            for k in range(start, min(start + BLOCK, n_samples)):
                loop.sample(abs(k * dt - PLUG_T_MIN) < 1e-9)
    print(f'q3 plug case, {args.tanks} tanks, N = {MpcSettings().horizon_steps}, '
          f'{n_samples} samples per formulation; solve time per sample:')
    for loop in loops.values():
        print(loop.summary())
    if IPOPT in loops:
        ref = loops[IPOPT]
        ref_median = float(np.median(ref.times[1:]))
        for name, loop in loops.items():
            if name == IPOPT:
                continue
            ratio = ref_median / float(np.median(loop.times[1:]))
            dh = float(np.max(np.abs(np.array(loop.levels) - np.array(ref.levels))))
            dq = float(np.max(np.abs(np.array(loop.flows) - np.array(ref.flows))))
            print(f'{name}: ratio of medians IPOPT / QP = {ratio:.1f}x; closed loop vs IPOPT: '
                  f'max |dh| {dh:.1e} m, max |dq| {dq:.2f} kg/min')
    return 0


if __name__ == '__main__':
    sys.exit(main())
