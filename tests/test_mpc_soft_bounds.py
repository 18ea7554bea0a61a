"""Soft level bounds 0..height: the QP's exact-penalty shortcut equals the slack NLP.

Truth: IPOPT on the collocation NLP, which carries the slacks explicitly (tank_mpc.formulation).
The QP solves the hard-bounded problem and switches to its slack QP only when a measured level
is out of range or a bound multiplier exceeds the linear penalty (tank_mpc.qp). Either way
both must give the same plan, and the problem stays feasible.

Tolerances: first move 0.02 kg/min; the plan 2 kg/min (its tail, where a flow bound is only
weakly active, is set by the solvers' tolerances); predicted levels 1e-4 m; cost 1e-6.
"""
from numpy.testing import assert_allclose
import pytest

from tank_mpc import LineMpc, MpcSettings
from tank_plant.model import LineParams

#: Its tests share a module-scoped fixture: one xdist worker builds it (conftest.py).
pytestmark = pytest.mark.xdist_group('test_mpc_soft_bounds')

PLUGGED_OUT = [9000.0, 9000.0, 9000.0, 0.0]
PLUGGED_IN = [0.0, 9000.0, 9000.0, 9000.0]

CASES = [
    # name, levels, maxima, level setpoints, linear penalty, QP path, level limit
    ('full tank, exact penalty', [4.0, 4.0, 7.97], PLUGGED_OUT, [4.0, 4.0, 7.97], 1e5,
     'hard', (2, 8.0)),
    ('empty tank, exact penalty', [0.03, 4.0, 4.0], PLUGGED_IN, [0.03, 4.0, 4.0], 1e5,
     'hard', (0, 0.0)),
    ('full tank, penalty below the multiplier', [4.0, 4.0, 7.97], PLUGGED_OUT,
     [4.0, 4.0, 7.97], 10.0, 'soft', (2, 8.0)),
    ('measured above the height', [4.0, 4.0, 8.2], PLUGGED_OUT, [4.0] * 3, 1e5, 'soft',
     (2, 8.2)),
]


@pytest.fixture(scope='module')
def params():
    return LineParams()


@pytest.fixture(scope='module')
def line_mpc(params):
    """The MPC of a formulation and slack weight, built once and reset before each use.

    Building takes a second or two; a reset controller (no warm start, no plan, no failure
    count) is the controller a fresh build gives.
    """
    built = {}

    def get(formulation, rho1):
        if (formulation, rho1) not in built:
            built[formulation, rho1] = LineMpc(params, MpcSettings(
                formulation=formulation, level_slack_linear_weight=rho1, time_budget_s=30.0))
        built[formulation, rho1].reset()
        return built[formulation, rho1]
    return get


@pytest.mark.parametrize('name, levels, maxima, setpoints, rho1, path, limit', CASES,
                         ids=[c[0] for c in CASES])
def test_qp_equals_the_slack_nlp(line_mpc, name, levels, maxima, setpoints, rho1, path,
                                 limit):
    results = {}
    for formulation in ('qp', 'ipopt'):
        mpc = line_mpc(formulation, rho1)
        if formulation == 'qp':
            soft_before = mpc.formulation.soft_solves
        results[formulation] = mpc.step(levels, [4500.0] * 4, maxima, 4500.0, setpoints)
        if formulation == 'qp':
            soft_solves = mpc.formulation.soft_solves - soft_before
    qp, nlp = results['qp'], results['ipopt']
    assert qp.success and nlp.success, (qp.status, nlp.status)
    assert soft_solves == (1 if path == 'soft' else 0), f'{name}: QP path {qp.status!r}'
    assert_allclose(qp.flows_kg_min, nlp.flows_kg_min, rtol=0, atol=0.02,
                    err_msg=f'{name}: first moves differ (kg/min)')
    assert_allclose(qp.planned_flows_kg_min, nlp.planned_flows_kg_min, rtol=0, atol=2.0,
                    err_msg=f'{name}: plans differ (kg/min)')
    assert_allclose(qp.planned_levels_m, nlp.planned_levels_m, rtol=0, atol=1e-4,
                    err_msg=f'{name}: predicted levels differ (m)')
    assert qp.cost == pytest.approx(nlp.cost, rel=1e-6)
    tank, bound = limit
    extreme = qp.planned_levels_m[:, tank].max() if bound > 1 else \
        qp.planned_levels_m[:, tank].min()
    if path == 'hard':
        assert extreme == pytest.approx(bound, abs=1e-6), f'{name}: the bound is active'
    elif rho1 < 1e3:
        assert abs(extreme - bound) > 1e-3, f'{name}: a cheap penalty lets the bound go'


def test_out_of_range_start_is_feasible_and_stops_the_inflow(params):
    # The outlet plugged completely and the level above the tank height: the hard QP would
    # be infeasible; the soft QP keeps the level where it is and stops the tank's inflow.
    mpc = LineMpc(params, MpcSettings())
    r = mpc.step([4.0, 4.0, 8.2], [4500.0] * 4, PLUGGED_OUT, 4500.0, [4.0] * 3)
    assert r.success, r.status
    assert 'soft QP' in r.status
    assert r.planned_levels_m[:, 2].max() == pytest.approx(8.2, abs=1e-6)
    assert_allclose(r.planned_flows_kg_min[-1, 2:], 0.0, rtol=0, atol=0.01,
                    err_msg='inflow and outflow of the full tank must stop')
