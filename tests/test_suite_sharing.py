"""How scripts/test.sh shares the tests out: a module's xdist_group keeps it on one worker.

Truth: pytest-xdist's documented ``--dist loadgroup``: every test of one group runs on one
worker, so a module-scoped fixture of the group (a line, a PLC, a closed-loop run) is built
once. Fixed defect: with pytest 9.2 (which keeps a node's id in ``_id``) xdist 3.8 adds the
group to a test's id in the field pytest no longer reads, and every grouped module was shared
out test by test: the MPC steady-state and alarm-scenario runs were made once per worker
(two setups of 230 s each in CI). requirements.txt pins the pytest the suite runs on.
"""
import subprocess
import sys

MODULE = '''
import os
import pytest

pytestmark = pytest.mark.xdist_group('shared_fixture')


@pytest.fixture(scope='module')
def built():
    with open('built.txt', 'a') as f:
        f.write(os.environ['PYTEST_XDIST_WORKER'] + '\\n')


@pytest.mark.parametrize('i', range(8))
def test_grouped(i, built):
    with open('ran.txt', 'a') as f:
        f.write(os.environ['PYTEST_XDIST_WORKER'] + '\\n')


@pytest.mark.parametrize('i', range(8))
def test_free(i):
    pass
'''


def test_a_group_runs_on_one_worker_and_builds_its_fixture_once(tmp_path):
    (tmp_path / 'pytest.ini').write_text('[pytest]\n')
    (tmp_path / 'test_grouped.py').write_text(MODULE)
    run = subprocess.run(
        [sys.executable, '-m', 'pytest', '-q', '-p', 'no:cacheprovider', '-n', '2',
         '--dist', 'loadgroup', '-c', str(tmp_path / 'pytest.ini'), '--rootdir',
         str(tmp_path), 'test_grouped.py'],
        cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    ran = (tmp_path / 'ran.txt').read_text().split()
    built = (tmp_path / 'built.txt').read_text().split()
    assert len(ran) == 8, ran
    assert len(set(ran)) == 1, f'the group ran on workers {sorted(set(ran))}'
    assert built == ran[:1], f'the module fixture was built on {built}'
