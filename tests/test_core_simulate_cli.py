"""scripts/simulate.py as a user runs it: a subprocess with the interpreter running pytest.

Source of truth: the command line in the script's docstring and docs/design.md's list of
metrics (§4, "metrics per run"), the output files of tank_sim.outputs (timeseries CSV,
metrics.json, plot), and the CSV column layout t_min, h1..hN, q0..qN, q0_max..qN_max,
tpm_setpoint, h1_sp..hN_sp.
"""
import json
import math
from pathlib import Path
import subprocess
import sys

import pytest

#: Its tests share a module-scoped fixture: one xdist worker builds it (conftest.py).
pytestmark = pytest.mark.xdist_group('test_core_simulate_cli')

SCRIPT = Path(__file__).resolve().parents[1] / 'scripts' / 'simulate.py'
METRIC_KEYS = ('max_abs_level_dev_m', 'iae_level_m_min', 'tpm_response_min',
               'throughput_loss_kg', 'flow_total_variation', 'overflow_events', 'dry_events',
               'final_levels_m', 'final_flows_kg_min')


def simulate(*args, timeout=120):
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True,
                          timeout=timeout)


def expected_header(n):
    return (['t_min'] + [f'h{i}' for i in range(1, n + 1)] + [f'q{j}' for j in range(n + 1)]
            + [f'q{j}_max' for j in range(n + 1)] + ['tpm_setpoint']
            + [f'h{i}_sp' for i in range(1, n + 1)])


@pytest.fixture(scope='module')
def compare_run(tmp_path_factory):
    out = tmp_path_factory.mktemp('sim') / 'out'
    proc = simulate('--structure', 'src', '--compare', 'src_bias,src_tracking',
                    '--scenario', 'q3_plug', '--duration', '30', '--out', str(out))
    return proc, out


def test_compare_run_writes_every_output(compare_run):
    proc, out = compare_run
    assert proc.returncode == 0, proc.stderr
    for name in ('timeseries.csv', 'timeseries_src_bias.csv', 'timeseries_src_tracking.csv',
                 'metrics.json', 'plot.png'):
        path = out / name
        assert path.is_file() and path.stat().st_size > 0, f'{name} missing or empty'
    assert (out / 'plot.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n', 'plot is not a PNG'


def test_metrics_json_has_one_object_per_structure_with_every_metric(compare_run):
    proc, out = compare_run
    metrics = json.loads((out / 'metrics.json').read_text())
    assert sorted(metrics) == ['src', 'src_bias', 'src_tracking']
    for structure, m in metrics.items():
        missing = [k for k in METRIC_KEYS if k not in m]
        assert not missing, f'{structure}: metrics.json lacks {missing}'
        assert len(m['max_abs_level_dev_m']) == 3 and len(m['iae_level_m_min']) == 3
        assert len(m['flow_total_variation']) == 4 and len(m['final_flows_kg_min']) == 4
        assert len(m['final_levels_m']) == 3
        assert all(math.isfinite(x) for x in m['final_levels_m'] + m['final_flows_kg_min'])
        assert m['overflow_events'] == [] and m['dry_events'] == []
    # The run is 30 min: src_tracking has moved the TPM, src not yet (windup, report fig. 14).
    assert metrics['src_tracking']['tpm_response_min'] <= 2.0
    assert metrics['src']['tpm_response_min'] is None


def test_csv_header_and_length(compare_run):
    proc, out = compare_run
    lines = (out / 'timeseries.csv').read_text().splitlines()
    assert lines[0].split(',') == expected_header(3)
    assert len(lines) == 1 + 30 * 6, 'one row per 10 s sample'
    first = [float(x) for x in lines[1].split(',')]
    assert first[:8] == [0.0, 4.0, 4.0, 4.0, 4500.0, 4500.0, 4500.0, 4500.0], 'nominal start'


def test_n_tanks_option_changes_the_columns(tmp_path):
    proc = simulate('--structure', 'src_tracking', '--scenario', 'q1_plug', '--tanks', '5',
                    '--duration', '2', '--no-plot', '--out', str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    header = (tmp_path / 'timeseries.csv').read_text().splitlines()[0].split(',')
    assert header == expected_header(5)
    assert not (tmp_path / 'plot.png').exists(), '--no-plot wrote a plot'


NO_PLOT_RUN = """
import runpy, sys
from tank_plant.model import LineParams
from tank_plant.scenario import load_scenario
from tank_sim.closed_loop import simulate
from tank_sim.outputs import write_outputs
# Everything the two scripts import, without running their main().
for script in sys.argv[2:]:
    runpy.run_path(script, run_name='imported_only')
params = LineParams()
record = simulate(params, 'src', load_scenario('q3_plug', params), duration_min=2)
write_outputs([record], sys.argv[1], plot=False)
print('matplotlib' in sys.modules)
"""


def test_a_run_without_a_plot_never_imports_matplotlib(tmp_path):
    """matplotlib is imported only to draw (2.0-2.8 s here): a --no-plot run of the
    simulator or of run_system.py, as every test and benchmark makes, does not pay for it."""
    scripts = [SCRIPT, SCRIPT.parent / 'run_system.py']
    proc = subprocess.run([sys.executable, '-c', NO_PLOT_RUN, str(tmp_path), *map(str, scripts)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ['False'], 'a run without a plot imported matplotlib'
    assert (tmp_path / 'metrics.json').exists() and not (tmp_path / 'plot.png').exists()


def test_unknown_scenario_name_fails_naming_it(tmp_path):
    proc = simulate('--structure', 'src', '--scenario', 'no_such_plug', '--out', str(tmp_path))
    assert proc.returncode != 0
    assert 'no_such_plug' in proc.stderr, proc.stderr
    assert not (tmp_path / 'metrics.json').exists()


def test_malformed_scenario_file_fails_naming_file_and_entry(tmp_path):
    bad = tmp_path / 'bad_plug.yaml'
    bad.write_text('events:\n  - {t_min: 10, kind: flow_max, target: 7, value: 3500}\n')
    proc = simulate('--structure', 'src', '--scenario', str(bad), '--out', str(tmp_path / 'o'))
    assert proc.returncode != 0
    assert str(bad) in proc.stderr and 'event 0' in proc.stderr, proc.stderr
    assert 'Traceback' not in proc.stderr, 'a malformed file must give a message, not a crash'


def test_unknown_structure_is_refused(tmp_path):
    proc = simulate('--structure', 'src', '--compare', 'src,nonsense', '--scenario', 'q3_plug',
                    '--out', str(tmp_path))
    assert proc.returncode != 0 and 'nonsense' in proc.stderr


@pytest.mark.parametrize('option', [['--dt', '0'], ['--dt', '-10'], ['--duration', '-5']])
def test_bad_sample_time_or_duration_is_refused_with_a_message(tmp_path, option):
    proc = simulate('--structure', 'src', '--scenario', 'q3_plug', '--no-plot',
                    '--out', str(tmp_path), *option)
    assert proc.returncode != 0, 'a bad --dt/--duration was accepted'
    assert option[0] in proc.stderr and 'Traceback' not in proc.stderr, proc.stderr
