"""The per-sample records built without their constructor (tank_msgs_py.records).

``records.from_fields`` skips a named tuple's generated ``__new__``, so nothing there checks
that every field is given. Here it is replaced by one that checks, and the simulator runs
every SRC structure through the samples that build each record: stations, level observer
(a stuck transmitter, a frozen one, noise) and the plant loop. A field added to a record
and forgotten at one of its ``from_fields`` calls fails here; and each record must be what
its class's own constructor makes of the same values.
"""
import pytest

from tank_msgs_py import records
from tank_plant.model import LineParams
from tank_plant.scenario import load_scenario
from tank_sim.closed_loop import simulate

STRUCTURES = ('pi_outlet', 'src', 'src_bias', 'src_tracking')
SCENARIOS = ('q3_plug_sensor_stuck', 'throughput_up_sensor_frozen', 'q3_plug_noise')
#: Every record that the per-sample code builds with from_fields.
RECORDS = {'StationInputs', 'StationOutput', 'DemandMsg', 'StationReply', 'Observation',
           'Reading'}


@pytest.fixture
def built(monkeypatch):
    seen = {}
    plain = records.from_fields

    def checked(cls, values):
        values = tuple(values)
        assert len(values) == len(cls._fields), \
            f'{cls.__name__}: {len(values)} values for the fields {cls._fields}'
        made = plain(cls, values)
        assert made == cls(*values) and type(made) is cls
        seen[cls.__name__] = seen.get(cls.__name__, 0) + 1
        return made
    monkeypatch.setattr(records, 'from_fields', checked)
    return seen


@pytest.mark.parametrize('structure', STRUCTURES)
def test_every_record_has_every_field(built, structure):
    params = LineParams(n_tanks=3)
    for name in SCENARIOS:
        simulate(params, structure, load_scenario(name, params), duration_min=40.0)
    assert RECORDS <= set(built), f'never built here: {sorted(RECORDS - set(built))}'
