"""The shipped parameter files are the ones the node specs give (tank_launch.parameter_files).

Truth: the generator run over the node specs run_system.py starts (tank_launch.line), against
the files in src/tank_plant/config/ byte for byte; and a spec changed in the generator's
input shows in its output (the check can fail). That every key is in its node's table and in
range is tests/test_system_line_parameters.py's.
"""
from pathlib import Path

import pytest

from tank_launch import parameter_files
from tank_msgs_py.contract import Structure

CONFIG = Path(__file__).resolve().parent.parent / 'src' / 'tank_plant' / 'config'


@pytest.fixture(scope='module')
def tables():
    return parameter_files.node_tables()


@pytest.mark.parametrize('structure', list(Structure))
def test_the_shipped_file_is_the_generated_one(structure, tables):
    path = CONFIG / parameter_files.file_name(structure)
    assert path.read_text() == parameter_files.render(structure, tables), \
        f'{path.name} is stale: python -m tank_launch.parameter_files --write {CONFIG}'


def test_the_files_follow_the_specs(tables, monkeypatch):
    real = parameter_files.specs

    def slower(structure):
        rows = real(structure)
        return [(n, pkg, exe, dict(p, speed=30.0) if exe == 'plant_node' else p)
                for n, pkg, exe, p in rows]
    monkeypatch.setattr(parameter_files, 'specs', slower)
    text = parameter_files.render(Structure.SRC_TRACKING, tables)
    assert '    speed: 30.0\n' in text and '    speed: 60.0\n' not in text


def test_check_reports_a_stale_file(tmp_path, tables):
    assert parameter_files.main(['--write', str(tmp_path)]) == 0
    assert parameter_files.main(['--check', str(tmp_path)]) == 0
    (tmp_path / 'src.yaml').write_text('plant: {}\n')
    assert parameter_files.main(['--check', str(tmp_path)]) == 1
