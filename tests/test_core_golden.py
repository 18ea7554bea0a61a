"""Golden runs: short closed-loop runs compared with stored text records (rtol 1e-10).

Each case is a 30-minute in-process run (tank_sim.closed_loop.simulate, 10 s samples) stored
with RunRecord.write_csv in tests/golden/. A golden run is not a truth of its own: it pins the
behaviour that the physics and report tests (test_core_closed_loop.py) accept, so that an
unintended change of any number shows up. After an intended change, regenerate the files and
review the diff:

    .venv/bin/python tests/test_core_golden.py --update
"""
from pathlib import Path
import sys

import numpy as np
from numpy.testing import assert_allclose
import pytest

from tank_plant.model import LineParams
from tank_plant.scenario import load_scenario
from tank_sim.closed_loop import simulate
from tank_sim.record import csv_header, RunRecord

GOLDEN_DIR = Path(__file__).resolve().parent / 'golden'
#: (structure, scenario, N, duration [min])
CASES = [
    ('src_tracking', 'q3_plug', 3, 30.0),
    ('src_bias', 'q1_plug', 3, 30.0),
]


def golden_path(structure, scenario, n, duration):
    return GOLDEN_DIR / f'{structure}_{scenario}_N{n}_{duration:g}min.csv'


def run_case(structure, scenario, n, duration):
    params = LineParams(n_tanks=n)
    return simulate(params, structure, load_scenario(scenario, params), duration)


def as_array(record):
    return np.array(list(record.rows()), dtype=float)


@pytest.mark.parametrize('case', CASES, ids=lambda c: f'{c[0]}-{c[1]}-N{c[2]}')
def test_golden_run(case, tmp_path):
    path = golden_path(*case)
    assert path.is_file(), f'{path} missing: run `python {Path(__file__).name} --update`'
    structure, scenario, n, duration = case
    header = path.read_text().splitlines()[0].split(',')
    assert header == csv_header(n), 'golden file header changed'
    golden = as_array(RunRecord.read_csv(path))
    record = run_case(*case)
    # Through the CSV, as the golden file was made: write_csv/read_csv must round-trip.
    record.write_csv(tmp_path / 'run.csv')
    fresh = as_array(RunRecord.read_csv(tmp_path / 'run.csv'))
    assert_allclose(fresh, as_array(record), rtol=0, atol=0,
                    err_msg='RunRecord CSV does not round-trip exactly')
    assert fresh.shape == golden.shape == (round(duration * 6), len(csv_header(n))), \
        'golden run length changed'
    assert_allclose(fresh, golden, rtol=1e-10, atol=0,
                    err_msg=f'{structure} on {scenario} differs from {path.name}')


def update():
    GOLDEN_DIR.mkdir(exist_ok=True)
    for case in CASES:
        path = golden_path(*case)
        run_case(*case).write_csv(path)
        print(f'wrote {path}')


if __name__ == '__main__':
    if sys.argv[1:] != ['--update']:
        sys.exit(f'usage: {sys.argv[0]} --update   (regenerates {GOLDEN_DIR}/*.csv)')
    update()
