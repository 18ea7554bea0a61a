"""Steady state of the MPC closed loop: physics truth, not a golden run.

Truth: after a plug the line can carry no more than its bottleneck, capacity = min(flow
maxima, TPM setpoint); at steady state mass balance makes every flow equal, so every flow
equals the capacity (the cost drives the flows to u_s = capacity) and the levels are back at
their setpoints. The plant conserves mass: inflow - outflow - overflow = change of holdup.

Tolerances: 5e-4 m and 0.5 kg/min after 300 min. The QP stops at hpipm's 1e-8 residuals;
where the steady state puts a flow exactly on its bound (q1 plug, two plugs) the interior
point keeps it ~0.2 kg/min inside, a steady offset of that size (0.01 kg/min at 1e-10).
"""
import numpy as np
from numpy.testing import assert_allclose
import pytest

from tank_mpc import LineMpc, MpcSettings
from mpc_runs import run_mpc
from tank_plant.model import LineParams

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


@pytest.fixture(scope='module')
def line_mpc():
    """A QP MPC (default settings) per line size, built once and reset before each run.

    Building the structured QP takes seconds; a reset controller (no warm start, no plan, no
    failure count) is the controller a fresh build gives.
    """
    built = {}

    def get(n_tanks):
        if n_tanks not in built:
            built[n_tanks] = LineMpc(LineParams(n_tanks=n_tanks), MpcSettings())
        built[n_tanks].reset()
        return built[n_tanks]
    return get


@pytest.mark.parametrize('name, n_tanks, changes, tpm, capacity', CASES,
                         ids=[c[0] for c in CASES])
def test_steady_state_runs_at_the_bottleneck_capacity(line_mpc, name, n_tanks, changes, tpm,
                                                      capacity):
    mpc = line_mpc(n_tanks)
    params = mpc.params
    run = run_mpc(mpc, RUN_MIN, changes=changes, tpm_setpoint_kg_min=tpm)
    assert all(r.success for r in run.results), f'{name}: a solve failed'
    assert run.overflow_kg == 0.0, f'{name}: a tank overflowed'
    assert_allclose(run.final_levels_m, 4.0, rtol=0, atol=5e-4,
                    err_msg=f'{name}: levels not back at the setpoint')
    assert_allclose(run.flows_kg_min[-1], capacity, rtol=0, atol=0.5,
                    err_msg=f'{name}: flows not at the bottleneck capacity')
    last_half_hour = slice(-180, None)
    assert_allclose(run.applied_kg_min[last_half_hour, 0].mean(), capacity, rtol=0, atol=0.5,
                    err_msg=f'{name}: throughput (q0) not at capacity')
    # Mass balance of the whole run (plant accounting, kg).
    holdup_change = float(np.dot(run.final_levels_m - 4.0, params.capacities_kg_per_m))
    assert_allclose(run.inflow_kg - run.outflow_kg - run.overflow_kg, holdup_change,
                    rtol=1e-9, atol=1e-6, err_msg=f'{name}: mass balance')


def test_tpm_setpoint_is_soft_a_drained_line_is_refilled_through_q0(line_mpc):
    # Not a report case: levels 0.5 m below setpoint, no plug. The TPM setpoint bounds
    # nothing (q0 is bounded by its maximum only), so the MPC refills with q0 above it.
    run = run_mpc(line_mpc(3), 120.0, levels_m=[3.5] * 3)
    assert run.flows_kg_min[:, 0].max() > 4500.0 + 100.0
    assert run.flows_kg_min[:, -1].min() < 4500.0 - 100.0
    assert_allclose(run.final_levels_m, 4.0, rtol=0, atol=5e-3,
                    err_msg='drained line not refilled within 2 h')
