"""The per-sample records built without their constructor (tank_msgs_py.records).

``records.from_fields`` skips a named tuple's generated ``__new__``, so nothing there checks
that every field is given. Here it is replaced by one that checks, and the simulator runs
every SRC structure through the samples that build each record: stations, level observer
(a stuck transmitter, a frozen one, noise) and the plant loop; the stations' replies and
outputs, which the in-process line takes field by field without them, are built here by the
nodes' calls (StationProtocol.answer, TankStation.step). A field added to a record and
forgotten at one of its ``from_fields`` calls fails here; and each record must be what its
class's own constructor makes of the same values.
"""
import math

import pytest

from tank_msgs_py import records
from tank_msgs_py.conditions import Conditions
from tank_plant.model import LineParams
from tank_plant.scenario import load_scenario
from tank_src_controllers.protocol import SrcLine, StationProtocol
from tank_src_controllers.structures import station_inputs, TankStation
from tank_sim.closed_loop import simulate

STRUCTURES = ('pi_outlet', 'src', 'src_bias', 'src_tracking')
SCENARIOS = ('q3_plug_sensor_stuck', 'throughput_up_sensor_frozen', 'q3_plug_noise')
#: Every record that the simulator's per-sample code builds with from_fields.
RECORDS = {'StationInputs', 'DemandMsg', 'Observation', 'Reading'}
#: The records of the nodes' calls only: a station node's reply (StationProtocol.answer) and
#: TankStation.step's output.
NODE_RECORDS = {'StationOutput', 'StationReply'}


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


@pytest.mark.parametrize('structure', STRUCTURES)
def test_the_nodes_records_have_every_field_and_answer_as_the_line_does(built, structure):
    params = LineParams(n_tanks=3)
    dt_s = 10.0
    conditions = Conditions.nominal(params, structure)
    applied = params.nominal_flows()
    line = SrcLine(params, dt_s, structure)
    protocols = [StationProtocol(TankStation(i, params, structure), 3, dt_s) for i in (1, 2, 3)]
    demands = [None] * 3
    for k in range(4):
        # Off their setpoints, differently each sample: the laws act (not a steady state).
        levels = [h + 0.1 * (k + 1) * (-1) ** i for i, h in enumerate(params.nominal_levels())]
        setpoints = [0.0] * 4
        downstream = None
        for i in (3, 2, 1):
            reply = protocols[i - 1].answer(k * dt_s, levels, conditions, applied, downstream,
                                            demands[i - 2] if i > 1 else None)
            downstream = demands[i - 1] = reply.demand
            first = reply.first_flow_index
            setpoints[first:first + len(reply.setpoints)] = reply.setpoints
        assert setpoints == line.step(k * dt_s, levels, conditions, applied)
        assert demands == line.demands
    station = TankStation(1, params, structure)
    station.step(station_inputs(1, levels, conditions.level_setpoints, conditions.flow_maxima,
                                conditions.tpm_setpoint, applied, math.inf, math.inf),
                 dt_s / 60.0)
    assert NODE_RECORDS <= set(built), f'never built here: {sorted(NODE_RECORDS - set(built))}'
