"""Checkpoints: a node restored from its saved state continues exactly as if never stopped.

Truth: the uninterrupted run of the same pure objects. The state goes through JSON (the
checkpoint file's format), so what a restarted node reads is what is compared.
"""
import json
import os

from numpy.testing import assert_allclose
import pytest

from tank_msgs_py import checkpoint
from tank_plant.model import LineParams, TankLine
from tank_plant.scenario import Conditions, load_scenario, ScenarioPlayer
from tank_src_controllers.protocol import SrcLine

DT_MIN = 10.0 / 60.0
PARAMS = LineParams()


def through_json(state):
    return json.loads(json.dumps(state))


def restarted(line, last_t_s):
    """New stations restored from the old ones' checkpoints (through JSON), given again the
    neighbours' demands of the last sample, as the latched demand topics give them."""
    new = SrcLine(PARAMS, DT_MIN * 60.0)
    for p, old in zip(new.protocols, line.protocols):
        p.restore(through_json(old.state()))
    new.demands = [d if d is not None and d.t_s == last_t_s else None for d in line.demands]
    return new


@pytest.mark.parametrize('structure', ['src', 'src_bias', 'src_tracking', 'pi_outlet'])
@pytest.mark.parametrize('scenario', ['q3_plug', 'q1_plug', 'two_plugs'])
def test_stations_restored_mid_run_continue_exactly(structure, scenario):
    """Run 60 min; at 20 min every station is replaced by a new one restored from JSON."""
    sc = load_scenario(scenario, PARAMS)

    def run(restart_at=None):
        line, plant = SrcLine(PARAMS, DT_MIN * 60.0, structure), TankLine(PARAMS)
        player, conditions = ScenarioPlayer(sc), Conditions.nominal(PARAMS, structure)
        applied, flows = PARAMS.nominal_flows(), []
        for k in range(360):
            if k == restart_at:
                line = restarted(line, (k - 1) * DT_MIN * 60.0)
            conditions, fired = player.advance(conditions, k * DT_MIN)
            for e in fired:
                if e.kind == 'flow_max':
                    plant.set_flow_maximum(e.target, e.value)
            setpoints = line.step(k * DT_MIN * 60.0, plant.levels_m, conditions, applied)
            applied = plant.step(setpoints, DT_MIN).applied_flows_kg_min
            flows.append(applied)
        return flows

    assert_allclose(run(restart_at=120), run(), rtol=0, atol=0,
                    err_msg=f'{structure} on {scenario}: restored stations diverge')


def test_plant_restored_from_json_continues_exactly(tmp_path):
    a, flows = TankLine(PARAMS), [5000.0, 4400.0, 4300.0, 3000.0]
    a.set_flow_maximum(3, 3000.0)
    for _ in range(700):           # past an overflow of tank 3 and into it
        a.step(flows, DT_MIN)
    checkpoint.save(tmp_path / 'plant.json', a.state())
    b = TankLine(PARAMS)
    b.restore(checkpoint.load(tmp_path / 'plant.json'))
    for _ in range(50):
        ra, rb = a.step(flows, DT_MIN), b.step(flows, DT_MIN)
        assert ra.events == rb.events
        assert_allclose(b.levels_m, a.levels_m, rtol=0, atol=0)
    assert b.total_overflow_kg == a.total_overflow_kg


def scratch_files(directory):
    return sorted(p.name for p in directory.iterdir() if p.name.endswith('.swap'))


@pytest.mark.parametrize('exchange', [True, False], ids=['exchange', 'replace'])
def test_a_checkpoint_is_never_half_written(tmp_path, monkeypatch, exchange):
    if not exchange:
        monkeypatch.setattr(checkpoint, '_exchange_works', False)
    path = tmp_path / 'state.json'
    # Longer, shorter, longer: a state written over a longer one leaves none of its tail.
    for k, text in enumerate(['x' * 5000, 'y', 'z' * 300, ''], start=1):
        checkpoint.save(path, {'k': k, 'text': text})
        assert checkpoint.load(path) == {'k': k, 'text': text}
        assert sorted(p.name for p in tmp_path.iterdir() if p.name != 'state.json') == \
            scratch_files(tmp_path), 'a file other than the state and its scratch is left'
        assert len(scratch_files(tmp_path)) <= 1, 'more than one scratch file of one process'
    assert checkpoint.load(tmp_path / 'none.json') is None
    (tmp_path / 'bad.json').write_text('{"k": ')
    with pytest.raises(ValueError, match='not a saved state'):
        checkpoint.load(tmp_path / 'bad.json')


class Killed(BaseException):
    """The process died here."""


REAL_PWRITE = os.pwrite


@pytest.mark.parametrize('exchange', [True, False], ids=['exchange', 'replace'])
@pytest.mark.parametrize('written', [0.5, 1.0], ids=['half_written', 'not_truncated'])
def test_a_save_killed_mid_write_leaves_the_previous_state(tmp_path, monkeypatch, exchange,
                                                           written):
    """A save dies after writing part of its bytes (or all, before the length is set): the
    state file still holds the previous save, and the next save is whole."""
    if not exchange:
        monkeypatch.setattr(checkpoint, '_exchange_works', False)
    path = tmp_path / 'state.json'
    checkpoint.save(path, {'k': 1, 'text': 'a' * 3000})
    checkpoint.save(path, {'k': 2, 'text': 'b' * 2000})

    def dying_pwrite(fd, data, offset):
        done = REAL_PWRITE(fd, data[:int(len(data) * written)], offset)
        if written < 1.0:
            raise Killed
        return done

    def dying_ftruncate(fd, length):
        raise Killed

    with monkeypatch.context() as m:
        m.setattr(checkpoint.os, 'pwrite', dying_pwrite)
        m.setattr(checkpoint.os, 'ftruncate', dying_ftruncate)
        with pytest.raises(Killed):
            checkpoint.save(path, {'k': 3})
    assert checkpoint.load(path) == {'k': 2, 'text': 'b' * 2000}
    checkpoint.save(path, {'k': 4})
    assert checkpoint.load(path) == {'k': 4}
