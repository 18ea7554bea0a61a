"""The distributed system in lockstep reproduces the in-process simulator, sample by sample.

Truth: simulate.py runs the same pure core in one process; the distributed run goes through
five OS processes and DDS. Equality to 1e-9 on every column of every sample means the
nodes compute the same thing in the same order with the same inputs (downstream first,
stamped samples, conditions applied at the same sample).
"""
import json

import pytest

from system_helpers import assert_records_equal, read_record, run_script

STRUCTURES = ('src', 'src_bias', 'src_tracking')


@pytest.mark.parametrize('scenario', ['q1_plug', 'q3_plug'])
def test_lockstep_equals_in_process(tmp_path, scenario):
    compare = ','.join(STRUCTURES[1:])
    run_script('run_system.py', '--structure', STRUCTURES[0], '--compare', compare,
               '--scenario', scenario, '--out', tmp_path / 'system', '--no-plot')
    run_script('simulate.py', '--structure', STRUCTURES[0], '--compare', compare,
               '--scenario', scenario, '--out', tmp_path / 'sim', '--no-plot')
    for j, structure in enumerate(STRUCTURES):
        name = 'timeseries.csv' if j == 0 else f'timeseries_{structure}.csv'
        system = read_record(tmp_path / 'system' / name)
        sim = read_record(tmp_path / 'sim' / name)
        assert len(system) == 1800, 'default 300 min of 10 s samples'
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
