"""Steady state of the MPC closed loop: physics truth, not a golden run.

Truth: after a plug the line can carry no more than its bottleneck, capacity = min(flow
maxima, TPM setpoint); at steady state mass balance makes every flow equal, so every flow
equals the capacity (the cost drives the flows to u_s = capacity) and the levels are back at
their setpoints. The plant conserves mass: inflow - outflow - overflow = change of holdup.

Tolerances: 5e-4 m and 0.5 kg/min after 300 min. The QP stops at hpipm's 1e-8 residuals;
where the steady state puts a flow exactly on its bound (q1 plug, two plugs) the interior
point keeps it ~0.2 kg/min inside, a steady offset of that size (0.01 kg/min at 1e-10).

The cases are independent runs of seconds each: they run two at a time in worker processes.
"""
from concurrent.futures import ProcessPoolExecutor
import multiprocessing

import numpy as np
from numpy.testing import assert_allclose
import pytest

from tank_mpc import LineMpc, MpcSettings
from mpc_runs import run_mpc
from tank_plant.model import LineParams

#: Long MPC runs to steady state (a minute here): the full suite only.
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group('test_mpc_steady_state')]

RUN_MIN = 300.0

CASES = [
    # name, n_tanks, flow-maximum changes (flow, value, t_min), TPM setpoint, capacity
    ('q3 plug', 3, [(3, 3500.0, 10.0)], 4500.0, 3500.0),
    ('q1 plug', 3, [(1, 2250.0, 10.0)], 4500.0, 2250.0),
    ('TPM below the plug', 3, [(3, 3500.0, 10.0)], 3000.0, 3000.0),
    ('two plugs', 3, [(1, 3000.0, 10.0), (3, 3500.0, 10.0)], 4500.0, 3000.0),
    ('plug cleared', 3, [(3, 3500.0, 10.0), (3, 9000.0, 100.0)], 4500.0, 4500.0),
    ('5 tanks, q2 plug', 5, [(2, 2800.0, 10.0)], 4500.0, 2800.0),
]
IDS = [c[0] for c in CASES]


#: This process's MPC (default settings) per line size: building the QP takes a second or
#: two, and a reset controller (no warm start, no plan, no failure count) is a fresh one.
_BUILT = {}


def line_mpc(n_tanks):
    if n_tanks not in _BUILT:
        _BUILT[n_tanks] = LineMpc(LineParams(n_tanks=n_tanks), MpcSettings())
    _BUILT[n_tanks].reset()
    return _BUILT[n_tanks]


def closed_loop_summary(name):
    """Run case ``name`` for RUN_MIN; what the test asserts on (small, so it pickles fast)."""
    _name, n_tanks, changes, tpm, _capacity = CASES[IDS.index(name)]
    run = run_mpc(line_mpc(n_tanks), RUN_MIN, changes=changes, tpm_setpoint_kg_min=tpm)
    return dict(all_solved=all(r.success for r in run.results), overflow_kg=run.overflow_kg,
                final_levels_m=run.final_levels_m, last_flows_kg_min=run.flows_kg_min[-1],
                q0_last_half_hour=run.applied_kg_min[-180:, 0].mean(),
                inflow_kg=run.inflow_kg, outflow_kg=run.outflow_kg)


@pytest.fixture(scope='module')
def closed_loops():
    """Every case's closed loop (a future), two at a time in spawned worker processes.

    The pool is joined when the module's tests are done; a case that raises fails alone.
    """
    context = multiprocessing.get_context('spawn')
    # Longest first (five tanks), so that the two workers finish together.
    names = sorted(IDS, key=lambda name: -CASES[IDS.index(name)][1])
    with ProcessPoolExecutor(max_workers=2, mp_context=context) as pool:
        yield {name: pool.submit(closed_loop_summary, name) for name in names}


@pytest.mark.parametrize('name, n_tanks, changes, tpm, capacity', CASES, ids=IDS)
def test_steady_state_runs_at_the_bottleneck_capacity(closed_loops, name, n_tanks, changes,
                                                      tpm, capacity):
    params = LineParams(n_tanks=n_tanks)
    run = closed_loops[name].result()
    assert run['all_solved'], f'{name}: a solve failed'
    assert run['overflow_kg'] == 0.0, f'{name}: a tank overflowed'
    assert_allclose(run['final_levels_m'], 4.0, rtol=0, atol=5e-4,
                    err_msg=f'{name}: levels not back at the setpoint')
    assert_allclose(run['last_flows_kg_min'], capacity, rtol=0, atol=0.5,
                    err_msg=f'{name}: flows not at the bottleneck capacity')
    assert_allclose(run['q0_last_half_hour'], capacity, rtol=0, atol=0.5,
                    err_msg=f'{name}: throughput (q0) over the last half hour not at capacity')
    # Mass balance of the whole run (plant accounting, kg).
    holdup_change = float(np.dot(run['final_levels_m'] - 4.0, params.capacities_kg_per_m))
    assert_allclose(run['inflow_kg'] - run['outflow_kg'] - run['overflow_kg'], holdup_change,
                    rtol=1e-9, atol=1e-6, err_msg=f'{name}: mass balance')


def test_tpm_setpoint_is_soft_a_drained_line_is_refilled_through_q0():
    # Not a report case: levels 0.5 m below setpoint, no plug. The TPM setpoint bounds
    # nothing (q0 is bounded by its maximum only), so the MPC refills with q0 above it.
    run = run_mpc(line_mpc(3), 120.0, levels_m=[3.5] * 3)
    assert run.flows_kg_min[:, 0].max() > 4500.0 + 100.0
    assert run.flows_kg_min[:, -1].min() < 4500.0 - 100.0
    assert_allclose(run.final_levels_m, 4.0, rtol=0, atol=5e-3,
                    err_msg='drained line not refilled within 2 h')
