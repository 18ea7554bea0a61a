"""The composed line (``run_system.py --compose``): every node but the plant in one container
process, on one executor. Truth: the in-process simulator (simulate.py), equal to 1e-9 in
lockstep as the line of separate processes is (test_system_lockstep.py, test_system_scale.py),
on a plug that falls inside the run, at 3, 20 and MAX_TANKS tanks.

The container's faults (killed, hung) are rows of the fault matrix (test_fault_matrix.py).
"""
import json

import numpy as np
import pytest

from system_helpers import assert_records_equal, PATIENT_LOCKSTEP, PATIENT_LOCKSTEP_WAIT_S, \
    read_record, run_script
from tank_launch.line import LINE_CONTAINER
from tank_msgs_py.param_table import MAX_TANKS

pytestmark = pytest.mark.slow

#: (tanks, simulated minutes): the plug at 2 min falls inside each run.
LINES = [(3, 30), (20, 5), (MAX_TANKS, 5)]


@pytest.mark.parametrize('tanks, duration_min', LINES, ids=[f'{n}_tanks' for n, _ in LINES])
def test_composed_lockstep_equals_in_process(tmp_path, tanks, duration_min):
    scenario = tmp_path / 'plug_early.yaml'
    scenario.write_text('name: plug_early\nevents:\n'
                        f'  - {{t_min: 2, kind: flow_max, target: {tanks}, value: 3500}}\n')
    args = ['--structure', 'src_tracking', '--scenario', scenario, '--tanks', tanks,
            '--duration', duration_min, '--no-plot']
    run_script('run_system.py', *args, '--compose', *PATIENT_LOCKSTEP, '--out',
               tmp_path / 'system', timeout_s=PATIENT_LOCKSTEP_WAIT_S)
    run_script('simulate.py', *args, '--out', tmp_path / 'sim')
    system = read_record(tmp_path / 'system' / 'timeseries.csv')
    assert len(system) == duration_min * 6, '10 s samples'
    assert_records_equal(system, read_record(tmp_path / 'sim' / 'timeseries.csv'), atol=1e-9,
                         what=f'composed, N = {tanks}')
    q0 = np.array(system.flows)[:, 0]
    assert q0[0] == 4500.0 and q0[-1] < 4500.0, 'the TPM moved after the plug'
    # The line ran as two processes: the plant, and the container with every other node.
    processes = json.loads((tmp_path / 'system' / 'processes.json').read_text())
    assert sorted(processes) == sorted(['plant', LINE_CONTAINER]), processes


def test_composed_mpc_equals_in_process_mpc(tmp_path):
    """The MPC in the container (its process-wide malloc tuning not done there): the same
    QP on the same inputs, equal up to the solver's floating point (test_system_mpc.py)."""
    args = ['--structure', 'mpc', '--scenario', 'q3_plug', '--duration', 20, '--no-plot']
    run_script('run_system.py', *args, '--compose', '--out', tmp_path / 'system')
    run_script('simulate.py', *args, '--out', tmp_path / 'sim')
    assert_records_equal(read_record(tmp_path / 'system' / 'timeseries.csv'),
                         read_record(tmp_path / 'sim' / 'timeseries.csv'), atol=1e-6,
                         what='composed mpc node vs in-process')
    processes = json.loads((tmp_path / 'system' / 'processes.json').read_text())
    assert sorted(processes) == sorted(['plant', LINE_CONTAINER]), processes
