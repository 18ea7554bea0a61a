#!/usr/bin/env python3
"""Benchmark the MPC formulations: build time, and solve time per sample side by side.

Closed loop with the plant model (tank_plant.model.TankLine), the report's q3 plug case:
levels 4 m, flows 4500 kg/min, the maximum of the last flow q_N lowered 4500 -> 3500 kg/min
at t = 10 min, 120 simulated minutes, 10 s samples (720 solves per formulation). The closed
loops run side by side, in turns of 30 samples each: long enough for warm caches (one sample
of each in turn charges each solver for the caches the others evicted), short enough that
a change in the machine's load hits all of them alike. Prints the build time of each
formulation, the per-sample solve time (LineMpc's ``solve_time_s``: median, p95, max over
the warm samples; the first, cold solve separately), the ratio of the medians to IPOPT's and
how closely each closed loop follows IPOPT's.

    python scripts/bench_mpc.py                         # IPOPT collocation vs the QP (hpipm)
    python scripts/bench_mpc.py --qp-solvers hpipm,piqp,hpipm:res_m_max=1e-7
    python scripts/bench_mpc.py --tanks 20 --build-only # build time only
    python scripts/bench_mpc.py --tanks 20 --build-only --with-conic  # and CasADi's hpipm path
    python scripts/bench_mpc.py --write-doc             # measure and write docs/mpc_benchmark.md

A QP solver may carry options (hpipm's, or its CasADi plugin's): ``name:key=value;key=value``.
``hpipm`` is hpipm called directly (the default), ``hpipm_conic`` the same QP through CasADi's
hpipm interface. Like the
MPC node, the benchmark first lets glibc keep the solver's freed memory
(tank_mpc.process_memory.keep_freed_solver_memory); ``--no-memory-tuning`` measures without.

A benchmark, not a test: the numbers depend on the machine and its load (reported with them).
"""
from __future__ import annotations

import argparse
import ast
from datetime import datetime, timezone
import os
from pathlib import Path
import platform
import statistics
import subprocess
import sys
import time
from typing import Dict, List, Optional, Sequence, Tuple

import casadi as ca
import numpy as np

from tank_mpc import LineMpc, MpcSettings
from tank_mpc.process_memory import keep_freed_solver_memory
from tank_mpc.qp_conic import options_key
from tank_plant.model import LineParams, TankLine

ROOT = Path(__file__).resolve().parents[1]
PLUG_MAX_KG_MIN = 3500.0
PLUG_T_MIN = 10.0
IPOPT = 'ipopt (collocation)'
BLOCK = 30
#: What --write-doc measures: build times at these sizes, the closed loops at 3 tanks.
DOC_BUILD_TANKS = (3, 10, 20)
DOC_QP_SOLVERS = 'hpipm,hpipm_conic,hpipm:res_m_max=1e-7,piqp,osqp'
#: Generous: a benchmark measures, it must not fall back on the last plan.
BUDGET_S = 60.0


def qp_variant(spec: str) -> Tuple[str, str, Dict]:
    """``'hpipm:res_m_max=1e-7'`` -> (label, solver, solver_options)."""
    solver, _, options = spec.partition(':')
    plugin_options = {}
    for item in filter(None, options.split(';')):
        key, _, value = item.partition('=')
        plugin_options[key.strip()] = ast.literal_eval(value.strip())
    label = f'qp {solver}' + (f' ({options})' if options else '')
    return label, solver, ({options_key(solver): plugin_options} if plugin_options else {})


class Loop:
    """One closed loop: an MPC, its own plant, and what it measured."""

    def __init__(self, name: str, settings: MpcSettings, params: LineParams):
        self.name = name
        self.params = params
        start = time.perf_counter()
        self.mpc = LineMpc(params, settings)
        self.build_s = time.perf_counter() - start
        self.setup_s = getattr(self.mpc.formulation, 'solver_setup_s', None)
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
            self.plant.set_flow_maximum(p.n_flows - 1, PLUG_MAX_KG_MIN)
        self.levels.append(list(self.plant.levels_m))
        result = self.mpc.step(self.plant.levels_m, self.prev, self.plant.flow_maxima_kg_min,
                               p.q_nominal_kg_min, p.nominal_levels())
        self.times.append(result.solve_time_s)
        self.iterations.append(result.iterations)
        self.failures += not result.success
        self.prev = self.plant.step(result.flows_kg_min, self.mpc.settings.dt_min)\
            .applied_flows_kg_min
        self.flows.append(result.flows_kg_min)

    def stats(self) -> Dict[str, float]:
        warm = np.array(self.times[1:]) * 1e3
        its = self.iterations[1:]
        return {'cold_ms': self.times[0] * 1e3, 'median_ms': float(np.median(warm)),
                'p95_ms': float(np.percentile(warm, 95)), 'max_ms': float(warm.max()),
                'iter_median': statistics.median(its), 'iter_max': max(its),
                'failures': self.failures}

    def summary(self) -> str:
        s = self.stats()
        return (f'{self.name:<30} build {self.build_s:6.2f} s  cold {s["cold_ms"]:6.1f} ms  '
                f'median {s["median_ms"]:6.2f} ms  p95 {s["p95_ms"]:6.2f} ms  '
                f'max {s["max_ms"]:6.2f} ms  iterations median {s["iter_median"]:.0f} '
                f'max {s["iter_max"]}  failed solves {s["failures"]}')


def run_loops(n_tanks: int, minutes: float, qp_solvers: Sequence[str], with_ipopt: bool,
              ipopt_options: Dict) -> Dict[str, Loop]:
    """Build every formulation, then run their closed loops side by side in blocks."""
    params = LineParams(n_tanks=n_tanks)
    loops: Dict[str, Loop] = {}
    if with_ipopt:
        loops[IPOPT] = Loop(IPOPT, MpcSettings(formulation='ipopt', time_budget_s=BUDGET_S,
                                               solver_options=ipopt_options), params)
    for spec in qp_solvers:
        label, solver, options = qp_variant(spec)
        loops[label] = Loop(label, MpcSettings(formulation='qp', solver=solver,
                                               solver_options=options,
                                               time_budget_s=BUDGET_S), params)
    dt = MpcSettings().dt_min
    n_samples = int(round(minutes / dt))
    # Blocks of samples in turn: each solver runs BLOCK samples in a row (its caches warm,
    # as in the MPC node), and load changes of the machine still hit all of them alike.
    for start in range(0, n_samples, BLOCK):
        for loop in loops.values():
            for k in range(start, min(start + BLOCK, n_samples)):
                loop.sample(abs(k * dt - PLUG_T_MIN) < 1e-9)
    return loops


def comparison(loops: Dict[str, Loop], name: str) -> Optional[Dict[str, float]]:
    """Ratio of IPOPT's median to this loop's, and the largest closed-loop differences."""
    if IPOPT not in loops or name == IPOPT:
        return None
    ref, loop = loops[IPOPT], loops[name]
    return {'ratio': float(np.median(ref.times[1:]) / np.median(loop.times[1:])),
            'dh_m': float(np.max(np.abs(np.array(loop.levels) - np.array(ref.levels)))),
            'dq_kg_min': float(np.max(np.abs(np.array(loop.flows) - np.array(ref.flows))))}


def build_times(n_tanks: int, with_ipopt: bool, with_conic: bool = False) -> Dict[str, float]:
    """Build (construction) time of LineMpc for the QP (hpipm called directly; with
    ``with_conic`` also through CasADi's hpipm interface) and, optionally, IPOPT [s]."""
    params = LineParams(n_tanks=n_tanks)
    start = time.perf_counter()
    qp = LineMpc(params, MpcSettings(formulation='qp'))
    row = {'qp_s': time.perf_counter() - start, 'setup_s': qp.formulation.solver_setup_s,
           'variables': qp.formulation.n_variables}
    del qp
    if with_conic:
        start = time.perf_counter()
        conic = LineMpc(params, MpcSettings(formulation='qp', solver='hpipm_conic'))
        row['conic_s'] = time.perf_counter() - start
        row['conic_setup_s'] = conic.formulation.solver_setup_s
        del conic
    if with_ipopt:
        start = time.perf_counter()
        LineMpc(params, MpcSettings(formulation='ipopt'))
        row['ipopt_s'] = time.perf_counter() - start
    return row


def machine() -> Dict[str, str]:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                cpu = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    try:
        def git(*args):
            return subprocess.run(['git', *args], cwd=ROOT, capture_output=True, text=True,
                                  check=True).stdout.strip()
        commit = git('rev-parse', '--short', 'HEAD')
        # The code measured, not this document: changes under src/ and scripts/ only.
        if git('status', '--porcelain', '--', 'src', 'scripts'):
            commit += ' with uncommitted changes to src/ or scripts/'
    except (OSError, subprocess.CalledProcessError):
        commit = 'unknown'
    return {'cpu': cpu, 'cores': str(os.cpu_count()), 'python': platform.python_version(),
            'casadi': ca.__version__, 'numpy': np.__version__, 'commit': commit}


def load_average() -> str:
    try:
        return ' / '.join(f'{v:.2f}' for v in os.getloadavg())
    except OSError:
        return 'unknown'


def write_doc(path: Path, builds: Dict[int, Dict[str, float]], loops: Dict[str, Loop],
              minutes: float, info: Dict[str, str], loads: Sequence[str],
              memory_tuned: bool, seconds: float) -> None:
    n_samples = len(next(iter(loops.values())).times)
    lines = [
        '<!-- Generated by scripts/bench_mpc.py --write-doc; do not edit. Regenerate with: '
        '.venv/bin/python scripts/bench_mpc.py --write-doc -->',
        '',
        '# MPC benchmark: build time and solve time per sample',
        '',
        '_Generated by `scripts/bench_mpc.py --write-doc`; do not edit by hand. All numbers '
        'below come from one run on the machine described at the end; they depend on the '
        'machine and on its load, which is reported with them._',
        '',
        '## Build time',
        '',
        'Construction of `LineMpc` (default settings, N = 360). For the QP both QPs '
        '(hard-bounded and soft), with hpipm called directly (`hpipm`, the default: '
        'tank_mpc.hpipm, set-up = the stage split and hpipm\'s workspace) and through '
        'CasADi\'s hpipm interface (`hpipm_conic`: its `HpipmInterface::init` assigns the '
        'dense block pattern of each of the N stages into one growing sparse matrix, so its '
        'set-up grows with N^2 and with the square of the stage size); for IPOPT the '
        'collocation NLP.',
        '',
        '| tanks | QP variables | QP build `hpipm` [s] | of which set-up [s] '
        '| QP build `hpipm_conic` [s] | of which set-up [s] | IPOPT build [s] |',
        '|---:|---:|---:|---:|---:|---:|---:|',
    ]
    for n, row in builds.items():
        def cell(key):
            return f'{row[key]:.2f}' if key in row else '-'
        lines.append(f'| {n} | {row["variables"]} | {cell("qp_s")} | {cell("setup_s")} '
                     f'| {cell("conic_s")} | {cell("conic_setup_s")} | {cell("ipopt_s")} |')
    lines += [
        '',
        '## Solve time per sample, side by side',
        '',
        f'q3 plug closed loop (the last flow limited to {PLUG_MAX_KG_MIN:.0f} kg/min at '
        f'{PLUG_T_MIN:g} min), 3 tanks, N = 360, {minutes:g} simulated minutes: '
        f'{n_samples} samples per formulation, run in turns of {BLOCK} samples. Solve time '
        '= `MpcResult.solve_time_s` (the formulation\'s solve, wall clock) over the warm '
        'samples; the first (cold) solve apart. Ratio = IPOPT\'s median / this median; '
        'max |dh|, |dq| = largest difference of the closed-loop levels and flows to '
        'IPOPT\'s. hpipm reports iterations, piqp and osqp do not (-1). Malloc tuning '
        f'(`keep_freed_solver_memory`, as in the MPC node): {"on" if memory_tuned else "off"}.',
        '',
        '| formulation | median [ms] | p95 [ms] | max [ms] | cold [ms] | iterations median '
        '(max) | failed | ratio | max abs dh [m] | max abs dq [kg/min] |',
        '|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|',
    ]
    for name, loop in loops.items():
        s, c = loop.stats(), comparison(loops, name)
        ratio, dh, dq = ((f'{c["ratio"]:.1f}x', f'{c["dh_m"]:.1e}', f'{c["dq_kg_min"]:.2f}')
                         if c else ('1x', '-', '-'))
        lines.append(f'| {name} | {s["median_ms"]:.2f} | {s["p95_ms"]:.2f} | '
                     f'{s["max_ms"]:.2f} | {s["cold_ms"]:.1f} | {s["iter_median"]:.0f} '
                     f'({s["iter_max"]}) | {s["failures"]} | {ratio} | {dh} | {dq} |')
    lines += [
        '',
        'Rows: `qp hpipm` is the default QP, hpipm called directly (hpipm stops when its mean '
        'complementarity `res_m_max` falls below `MpcSettings.tolerance` = 1e-8). '
        '`qp hpipm_conic` is the same QP with the same options through CasADi\'s hpipm '
        'interface, which allocates hpipm\'s workspace and projects H and A onto the stage '
        'blocks on every call. `qp hpipm (res_m_max=1e-7)` '
        'is the same QP stopped at a ten times larger mean complementarity, measured to show '
        'what that tolerance costs and buys; it is not the default because its plans keep a '
        'flow that sits on its bound with a vanishing multiplier further inside the bound '
        'than the unit tests allow (plans to 0.2 kg/min of IPOPT\'s in '
        'src/tank_mpc/test/test_tank_mpc_line_mpc.py, costs to 1e-6 in '
        'tests/test_mpc_soft_bounds.py). piqp and osqp are the other QP solvers the settings '
        'accept.',
        '',
        '## Machine',
        '',
        f'- CPU: {info["cpu"]}, {info["cores"]} logical cores, shared with other work',
        f'- load average (1 / 5 / 15 min): {loads[0]} at the start, {loads[1]} at the end',
        f'- Python {info["python"]}, CasADi {info["casadi"]}, numpy {info["numpy"]}',
        f'- code: commit {info["commit"]}',
        f'- measured {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, '
        f'{seconds / 60:.1f} min in all',
    ]
    path.write_text('\n'.join(lines) + '\n')


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--minutes', type=float, default=120.0, help='simulated minutes')
    parser.add_argument('--qp-solvers', default='hpipm',
                        help='comma-separated QP solvers (hpipm, piqp, osqp), each optionally '
                             'with plugin options: name:key=value;key=value')
    parser.add_argument('--no-ipopt', action='store_true', help='skip the IPOPT formulation')
    parser.add_argument('--tanks', type=int, default=3, help='number of tanks')
    parser.add_argument('--build-only', action='store_true',
                        help='only build the formulations and report their build times')
    parser.add_argument('--ipopt-options', default='',
                        help="extra IPOPT options, e.g. \"{'ipopt.mu_init': 0.1}\"")
    parser.add_argument('--no-memory-tuning', action='store_true',
                        help="leave glibc's malloc as it is (the MPC node tunes it)")
    parser.add_argument('--with-conic', action='store_true',
                        help="with --build-only: also build the QP through CasADi's hpipm "
                             'interface (solver hpipm_conic)')
    parser.add_argument('--write-doc', nargs='?', const=ROOT / 'docs' / 'mpc_benchmark.md',
                        type=Path, metavar='PATH',
                        help=f'measure build times at {DOC_BUILD_TANKS} tanks and the '
                             f'closed loops of {DOC_QP_SOLVERS} and IPOPT at 3 tanks, and '
                             'write them to PATH (default docs/mpc_benchmark.md)')
    args = parser.parse_args(argv)
    if args.tanks < 1:
        parser.error('--tanks must be at least 1')
    memory_tuned = False if args.no_memory_tuning else keep_freed_solver_memory()
    print(f'malloc keeps freed solver memory: {"yes" if memory_tuned else "no"}; '
          f'load average {load_average()}')
    extra = ast.literal_eval(args.ipopt_options) if args.ipopt_options else {}

    if args.write_doc:
        started, load_start, info = time.perf_counter(), load_average(), machine()
        builds = {}
        for n in DOC_BUILD_TANKS:
            builds[n] = row = build_times(n, with_ipopt=True, with_conic=True)
            print(f'{n} tanks: QP build {row["qp_s"]:.2f} s (set-up {row["setup_s"]:.2f} s), '
                  f'through CasADi\'s interface {row["conic_s"]:.2f} s, IPOPT build '
                  f'{row["ipopt_s"]:.2f} s', flush=True)
        loops = run_loops(3, args.minutes, DOC_QP_SOLVERS.split(','), True, extra)
        for loop in loops.values():
            print(loop.summary())
        write_doc(args.write_doc, builds, loops, args.minutes, info,
                  (load_start, load_average()), memory_tuned, time.perf_counter() - started)
        print(f'wrote {args.write_doc}')
        return 0

    solvers = [s.strip() for s in args.qp_solvers.split(',') if s.strip()]
    if args.build_only:
        row = build_times(args.tanks, with_ipopt=not args.no_ipopt,
                          with_conic=args.with_conic)
        ipopt = f', IPOPT build {row["ipopt_s"]:.2f} s' if 'ipopt_s' in row else ''
        conic = (f', through CasADi\'s hpipm interface {row["conic_s"]:.2f} s'
                 if 'conic_s' in row else '')
        print(f'{args.tanks} tanks, N = {MpcSettings().horizon_steps}: QP build '
              f'{row["qp_s"]:.2f} s (solver set-up {row["setup_s"]:.2f} s, '
              f'{row["variables"]} variables){conic}{ipopt}')
        return 0
    loops = run_loops(args.tanks, args.minutes, solvers, not args.no_ipopt, extra)
    n_samples = len(next(iter(loops.values())).times)
    print(f'q{args.tanks} plug case, {args.tanks} tanks, N = {MpcSettings().horizon_steps}, '
          f'{n_samples} samples per formulation; solve time per sample:')
    for loop in loops.values():
        print(loop.summary())
    for name in loops:
        c = comparison(loops, name)
        if c:
            print(f'{name}: ratio of medians IPOPT / QP = {c["ratio"]:.1f}x; closed loop vs '
                  f'IPOPT: max |dh| {c["dh_m"]:.1e} m, max |dq| {c["dq_kg_min"]:.2f} kg/min')
    print(f'load average at the end {load_average()}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
