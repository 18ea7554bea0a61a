"""The distributed system in lockstep reproduces the in-process simulator, sample by sample.

Truth: simulate.py runs the same pure core in one process; the distributed run goes through
five OS processes and DDS. Equality to 1e-9 on every column of every sample means the
nodes compute the same thing in the same order with the same inputs (downstream first,
stamped samples, conditions applied at the same sample).

The runs are as long as the scenarios' transients: on the q1 and q3 plugs (at 10 min) every
structure has moved the TPM and every flow has stopped moving (no change above 1 kg/min a
sample) by 85 min; what follows to the scenarios' 300 min is the same loop converging.
"""
import json

import numpy as np
import pytest

from system_helpers import assert_records_equal, read_record, run_script

STRUCTURES = ('src', 'src_bias', 'src_tracking')
DURATION_MIN = 90
SAMPLES = DURATION_MIN * 6  # 10 s samples


def assert_transient_in_run(record, what):
    """The TPM moved, and the flows stopped moving at least 5 min before the end."""
    flows = np.array(record.flows)
    assert np.abs(flows[:, 0] - flows[0, 0]).max() > 100.0, f'{what}: the TPM never moved'
    moving = np.nonzero(np.abs(np.diff(flows, axis=0)).max(axis=1) > 1.0)[0]
    assert moving[-1] + 1 < len(record) - 30, f'{what}: flows still moving at the end'


@pytest.mark.parametrize('scenario', ['q1_plug', 'q3_plug'])
def test_lockstep_equals_in_process(tmp_path, scenario):
    compare = ','.join(STRUCTURES[1:])
    args = ['--structure', STRUCTURES[0], '--compare', compare, '--scenario', scenario,
            '--duration', DURATION_MIN, '--no-plot']
    run_script('run_system.py', *args, '--out', tmp_path / 'system')
    run_script('simulate.py', *args, '--out', tmp_path / 'sim')
    for j, structure in enumerate(STRUCTURES):
        name = 'timeseries.csv' if j == 0 else f'timeseries_{structure}.csv'
        system = read_record(tmp_path / 'system' / name)
        sim = read_record(tmp_path / 'sim' / name)
        assert len(system) == SAMPLES, f'{DURATION_MIN} min of 10 s samples'
        assert_transient_in_run(sim, f'{structure} on {scenario}')
        assert_records_equal(system, sim, atol=1e-9, what=f'{structure} on {scenario}')
    system_metrics = json.loads((tmp_path / 'system' / 'metrics.json').read_text())
    sim_metrics = json.loads((tmp_path / 'sim' / 'metrics.json').read_text())
    for structure in STRUCTURES:
        assert system_metrics[structure]['final_levels_m'] == pytest.approx(
            sim_metrics[structure]['final_levels_m'], abs=1e-9)


def test_lockstep_n5_and_switching_scenario(tmp_path):
    """Five tanks, and structure switches fired by the scenario, still match exactly."""
    scenario = tmp_path / 'switching.yaml'
    scenario.write_text(
        'name: switching\nevents:\n'
        '  - {t_min: 10, kind: flow_max, target: 3, value: 3500}\n'
        '  - {t_min: 20, kind: structure, value: src_tracking}\n'
        '  - {t_min: 40, kind: structure, value: src_bias}\n')
    args = ['--structure', 'src_bias', '--scenario', scenario, '--tanks', 5,
            '--duration', 60, '--no-plot']
    run_script('run_system.py', *args, '--out', tmp_path / 'system')
    run_script('simulate.py', *args, '--out', tmp_path / 'sim')
    assert_records_equal(read_record(tmp_path / 'system' / 'timeseries.csv'),
                         read_record(tmp_path / 'sim' / 'timeseries.csv'), atol=1e-9,
                         what='N = 5 with switches')
