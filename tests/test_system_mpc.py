"""The MPC node in the distributed system: equal to the in-process MPC, and its failure policy.

Truth for the first test: the in-process closed loop with the same pure LineMpc. For the
failure test: the solver is forced to fail (IPOPT with an iteration limit of 1, which cannot
converge), so after `failures_until_failed` samples the node reports itself failed and the
supervisor must switch to its fallback SRC structure without a bump.
"""
import json

import numpy as np

from system_helpers import assert_records_equal, read_record, run_script
from tank_src_controllers.pi import level_pi_tuning
from tank_plant.model import LineParams

DT_MIN = 10.0 / 60.0


def test_mpc_node_equals_in_process_mpc(tmp_path):
    args = ['--structure', 'mpc', '--scenario', 'q3_plug', '--duration', 60, '--no-plot']
    run_script('run_system.py', *args, '--out', tmp_path / 'system')
    run_script('simulate.py', *args, '--out', tmp_path / 'sim')
    # The same QP on the same inputs: equal up to the solver's floating point.
    assert_records_equal(read_record(tmp_path / 'system' / 'timeseries.csv'),
                         read_record(tmp_path / 'sim' / 'timeseries.csv'), atol=1e-6,
                         what='mpc node vs in-process')


def test_failed_mpc_hands_over_to_src_bumplessly(tmp_path):
    failures = 3
    run_script('run_system.py', '--structure', 'mpc', '--scenario', 'q3_plug', '--duration', 30,
               '--no-plot', '--out', tmp_path, '--mpc-param', 'formulation:=ipopt',
               '--mpc-param', 'max_iterations:=1',
               '--mpc-param', f'failures_until_failed:={failures}')
    mpc_log = (tmp_path / 'logs' / 'mpc_mpc.log').read_text()
    supervisor_log = (tmp_path / 'logs' / 'mpc_supervisor.log').read_text()
    assert mpc_log.count('solve failed') >= failures, mpc_log
    assert 'MPC reports "failed' in supervisor_log and 'structure mpc -> src_tracking' in \
        supervisor_log, supervisor_log
    record = read_record(tmp_path / 'timeseries.csv')
    metrics = json.loads((tmp_path / 'metrics.json').read_text())['mpc']
    # The run completed on the fallback: levels near setpoint, flows at the plug's capacity.
    np.testing.assert_allclose(metrics['final_levels_m'], [4.0] * 3, atol=0.01)
    np.testing.assert_allclose(record.flows[-1], [3500.0] * 4, atol=1.0)
    # Bumpless: no sample moves a flow by more than a PI move can, |Kc| (|de| + dt/tau_I |e|)
    # (the failed MPC holds the flows, so before the switch nothing moves at all), except the
    # plug sample itself, where src_tracking moves the TPM to the new capacity at once.
    params = LineParams()
    kc, tau_i = level_pi_tuning(params.areas_m2[0], params.rho_kg_m3)
    for k in range(1, len(record)):
        if record.flow_maxima[k] != record.flow_maxima[k - 1]:
            continue
        bound = max(abs(kc) * (abs(h - h_prev) + DT_MIN / tau_i * abs(h - 4.0))
                    for h, h_prev in zip(record.levels[k], record.levels[k - 1]))
        jump = max(abs(a - b) for a, b in zip(record.flows[k], record.flows[k - 1]))
        assert jump <= bound + 1e-6, f'sample {k}: flow jump {jump:.3f} > PI move {bound:.3f}'
