"""The distributed system in lockstep reproduces the in-process simulator, sample by sample.

Truth: simulate.py runs the same pure core in one process; the distributed run goes through
five OS processes and DDS. Equality to 1e-9 on every column of every sample means the
nodes compute the same thing in the same order with the same inputs (downstream first,
stamped samples, conditions applied at the same sample).

The runs hold what the report's figures show of each structure: the plug at 10 min, the
windup until the TPM moves (up to 37 min later for src on the q3 plug) and every tank's
largest level deviation, with the levels on their way back (checked below on each run):
30 min on the q1 plug, 60 min on the q3 plug. The rest of the scenarios' 300 min is the
same loop converging.
"""
import json

import numpy as np
import pytest

from system_helpers import assert_records_equal, read_record, run_script

pytestmark = pytest.mark.slow

STRUCTURES = ('src', 'src_bias', 'src_tracking')
DURATION_MIN = {'q1_plug': 30, 'q3_plug': 60}


def assert_transient_in_run(record, what):
    """The TPM moved, and every tank's largest deviation came 5 min or more before the end."""
    flows = np.array(record.flows)
    assert np.abs(flows[:, 0] - flows[0, 0]).max() > 100.0, f'{what}: the TPM never moved'
    deviation = np.abs(np.array(record.levels) - np.array(record.level_setpoints))
    peaks = deviation.argmax(axis=0)
    assert peaks.max() < len(record) - 30, f'{what}: deviations still growing ({peaks})'


@pytest.mark.parametrize('scenario', sorted(DURATION_MIN))
def test_lockstep_equals_in_process(tmp_path, scenario):
    compare = ','.join(STRUCTURES[1:])
    args = ['--structure', STRUCTURES[0], '--compare', compare, '--scenario', scenario,
            '--duration', DURATION_MIN[scenario], '--no-plot']
    run_script('run_system.py', *args, '--out', tmp_path / 'system')
    run_script('simulate.py', *args, '--out', tmp_path / 'sim')
    for j, structure in enumerate(STRUCTURES):
        name = 'timeseries.csv' if j == 0 else f'timeseries_{structure}.csv'
        system = read_record(tmp_path / 'system' / name)
        sim = read_record(tmp_path / 'sim' / name)
        assert len(system) == DURATION_MIN[scenario] * 6, '10 s samples'
        assert_transient_in_run(sim, f'{structure} on {scenario}')
        assert_records_equal(system, sim, atol=1e-9, what=f'{structure} on {scenario}')
    system_metrics = json.loads((tmp_path / 'system' / 'metrics.json').read_text())
    sim_metrics = json.loads((tmp_path / 'sim' / 'metrics.json').read_text())
    for structure in STRUCTURES:
        assert system_metrics[structure]['final_levels_m'] == pytest.approx(
            sim_metrics[structure]['final_levels_m'], abs=1e-9)


def test_lockstep_n5_and_switching_scenario(tmp_path):
    """Five tanks, and structure switches fired by the scenario, still match exactly.

    No --duration: both scripts run the scenario's own duration_min.
    """
    scenario = tmp_path / 'switching.yaml'
    scenario.write_text(
        'name: switching\nduration_min: 60\nevents:\n'
        '  - {t_min: 10, kind: flow_max, target: 3, value: 3500}\n'
        '  - {t_min: 20, kind: structure, value: src_tracking}\n'
        '  - {t_min: 40, kind: structure, value: src_bias}\n')
    args = ['--structure', 'src_bias', '--scenario', scenario, '--tanks', 5, '--no-plot']
    run_script('run_system.py', *args, '--out', tmp_path / 'system')
    run_script('simulate.py', *args, '--out', tmp_path / 'sim')
    system = read_record(tmp_path / 'system' / 'timeseries.csv')
    assert len(system) == 360, "the scenario's 60 min of 10 s samples"
    assert_records_equal(system, read_record(tmp_path / 'sim' / 'timeseries.csv'), atol=1e-9,
                         what='N = 5 with switches')


def test_lockstep_unmeasured_plug_leak_noise_and_model_error(tmp_path):
    """What the controllers do not see plays the same over DDS: an unmeasured plug and a
    leak (the plant-only disturbances topic), level noise (the same seed) and model error
    (the controllers' area as a line parameter), equal to 1e-9 with the true and measured
    levels and the leaks in the record."""
    scenario = tmp_path / 'hidden.yaml'
    scenario.write_text(
        'name: hidden\nduration_min: 15\nevents:\n'
        '  - {t_min: 5, kind: flow_max, target: 3, value: 3500}\n'
        '  - {t_min: 5, kind: leak, target: 2, value: 300}\n')
    args = ['--structure', 'src_bias', '--compare', 'src_tracking', '--scenario', scenario,
            '--unmeasured', '--noise-m', 0.01, '--seed', 3, '--model-area-m2', 55.2655,
            '--no-plot']
    run_script('run_system.py', *args, '--out', tmp_path / 'system')
    run_script('simulate.py', *args, '--out', tmp_path / 'sim')
    for name in ('timeseries.csv', 'timeseries_src_tracking.csv'):
        system = read_record(tmp_path / 'system' / name)
        sim = read_record(tmp_path / 'sim' / name)
        assert len(system) == 90
        assert system.noisy and system.leaking, 'measured levels and leaks in the record'
        assert max(row[3] for row in system.flow_maxima) == 9000.0 > min(
            row[3] for row in system.flow_maxima), 'the plant applied the plug'
        assert_records_equal(system, sim, atol=1e-9, what=f'hidden disturbances, {name}')
        for column in ('measured_levels', 'leaks'):
            np.testing.assert_allclose(np.array(getattr(system, column)),
                                       np.array(getattr(sim, column)), rtol=0, atol=1e-9,
                                       err_msg=f'{name}: {column}')
