"""The MPC node in the distributed system: equal to the in-process MPC, and its failure policy.

Truth for the first test: the in-process closed loop with the same pure LineMpc (30 min:
the plug at 10 min and the MPC's largest moves, which come at once). For the failure test:
the solver is forced to fail (IPOPT with an iteration limit of 1, which cannot converge), so
after `failures_until_failed` samples the node reports itself failed and the supervisor must
switch to its fallback SRC structure without a bump. What the nodes did is read from the
run's bag: the MPC's per-sample diagnostics, its status, and the structure in the conditions.
"""
import json

import numpy as np
from rosbags.highlevel import AnyReader

from system_helpers import assert_records_equal, read_record, run_script
from tank_msgs_py import contract
from tank_msgs_py.contract import Structure
from tank_src_controllers.pi import level_pi_tuning
from tank_plant.model import LineParams
import pytest

pytestmark = pytest.mark.slow

DT_MIN = 10.0 / 60.0


def bag_data(bag, topics):
    """``{topic: [msg.data, ...]}`` of ``topics`` in the bag, in recorded order."""
    found = {topic: [] for topic in topics}
    with AnyReader([bag]) as reader:
        connections = [c for c in reader.connections if c.topic in found]
        for connection, _t, raw in reader.messages(connections=connections):
            found[connection.topic].append(reader.deserialize(raw, connection.msgtype).data)
    return found


def test_mpc_node_equals_in_process_mpc(tmp_path):
    args = ['--structure', 'mpc', '--scenario', 'q3_plug', '--duration', 30, '--no-plot']
    run_script('run_system.py', *args, '--out', tmp_path / 'system')
    run_script('simulate.py', *args, '--out', tmp_path / 'sim')
    # The same QP on the same inputs: equal up to the solver's floating point.
    assert_records_equal(read_record(tmp_path / 'system' / 'timeseries.csv'),
                         read_record(tmp_path / 'sim' / 'timeseries.csv'), atol=1e-6,
                         what='mpc node vs in-process')


def test_failed_mpc_hands_over_to_src_bumplessly(tmp_path):
    failures = 3
    bag = tmp_path / 'bag'
    run_script('run_system.py', '--structure', 'mpc', '--scenario', 'q3_plug', '--duration', 30,
               '--no-plot', '--out', tmp_path, '--record', bag,
               '--mpc-param', 'formulation:=ipopt', '--mpc-param', 'max_iterations:=1',
               '--mpc-param', f'failures_until_failed:={failures}')
    data = bag_data(bag, (contract.MPC_DIAGNOSTICS, contract.MPC_STATUS, contract.CONDITIONS,
                          contract.STRUCTURE))
    # The MPC: every solve failed, counted in a row, and it reported itself failed.
    fields = contract.MPC_DIAGNOSTIC_FIELDS
    diagnostics = [dict(zip(fields, values)) for values in data[contract.MPC_DIAGNOSTICS]]
    assert len(diagnostics) >= failures, diagnostics
    assert [d['success'] for d in diagnostics] == [0.0] * len(diagnostics), diagnostics
    assert [d['consecutive_failures'] for d in diagnostics[:failures]] == [
        float(n) for n in range(1, failures + 1)], diagnostics
    statuses = data[contract.MPC_STATUS]
    assert statuses[0] == 'ok' and statuses[-1].startswith('failed'), statuses
    t_failed_s = next(d['t_s'] for d in diagnostics if d['consecutive_failures'] == failures)
    # The supervisor: mpc in the conditions until after the failure, the fallback from then on.
    structures = [(values[0], Structure.from_code(int(values[1])))
                  for values in data[contract.CONDITIONS]]
    switch = next(k for k, (_t, s) in enumerate(structures) if s != Structure.MPC)
    assert switch > 0 and structures[switch][0] > t_failed_s, (t_failed_s, structures[:10])
    assert {s for _t, s in structures[switch:]} == {contract.DEFAULT_FALLBACK}, structures
    assert data[contract.STRUCTURE][-1] == contract.DEFAULT_FALLBACK, data[contract.STRUCTURE]
    record = read_record(tmp_path / 'timeseries.csv')
    metrics = json.loads((tmp_path / 'metrics.json').read_text())['mpc']
    # The run completed on the fallback: levels near setpoint, flows at the plug's capacity.
    np.testing.assert_allclose(metrics['final_levels_m'], [4.0] * 3, atol=0.01)
    np.testing.assert_allclose(record.flows[-1], [3500.0] * 4, atol=1.0)
    # Bumpless: no sample moves a flow by more than a PI move can, |Kc| (|de| + dt/tau_I |e|)
    # (the failed MPC holds the flows, so before the switch nothing moves at all), except the
    # plug sample itself, where src_tracking moves the TPM to the new capacity at once.
    params = LineParams()
    kc, tau_i = level_pi_tuning(params.areas_m2[0], params.rho_kg_m3)
    for k in range(1, len(record)):
        if record.flow_maxima[k] != record.flow_maxima[k - 1]:
            continue
        bound = max(abs(kc) * (abs(h - h_prev) + DT_MIN / tau_i * abs(h - 4.0))
                    for h, h_prev in zip(record.levels[k], record.levels[k - 1]))
        jump = max(abs(a - b) for a, b in zip(record.flows[k], record.flows[k - 1]))
        assert jump <= bound + 1e-6, f'sample {k}: flow jump {jump:.3f} > PI move {bound:.3f}'
    # The operator is told: one mpc_fallback alarm, annunciated at the sample the fallback
    # applies from (the first of the SRC structure), with the supervisor's reason.
    alarms = json.loads((tmp_path / 'alarms.json').read_text())
    fallbacks = [e for e in alarms['alarms'] if e['kind'] == 'mpc_fallback'
                 and e['state'] == 'unacknowledged']
    assert len(fallbacks) == 1, alarms['alarms']
    assert fallbacks[0]['t_min'] * 60.0 == pytest.approx(structures[switch][0]), (
        fallbacks, structures[switch])
    assert 'MPC reports "failed' in fallbacks[0]['text'], fallbacks
