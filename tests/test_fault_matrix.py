"""Every row of the fault matrix (scripts/fault_matrix.py), run as a real-time subprocess case.

Each node kind (first, middle and last station, supervisor, MPC, plant, recorder), and two
pairs at once, is killed or hung while the line runs at x60 with a plug after the fault; the
PLC of a line against the PLC simulator is killed, hung or cut off the network (issue 18).
What must hold, per row:

* the run goes on to the end with every sample (run_system exits 0);
* a killed node is respawned once; the loss of any node (each beats on /diagnostics, the
  recorder too) is reported within 2 samples and within 500 ms of wall time;
* the plug after the fault is handled: the TPM moves, the line ends at the plug's capacity,
  no tank overflows, the levels stay where the fault-free run has them;
* the node's return moves no flow by more than the fault-free run does in the same samples
  plus one PI integral increment for a 5 cm error;
* the bag misses no sample, except when the recorder itself dies (then at most its last
  flush interval);
* a station's loss shows in its own flows only: they go without a fresh setpoint for 2
  samples or more, every other flow for fewer (its neighbours never stall);
* the MPC's loss: the supervisor falls back to the default SRC structure at most 3 samples
  after the fault (lost at the first sample after it, the fallback's conditions at most 2
  later) and stays there.
"""
import fcntl
import json
import runpy
from pathlib import Path

import pytest

from tank_msgs_py import contract
from tank_src_controllers.structures import TankStation
from tank_plant.model import LineParams

pytestmark = [pytest.mark.slow, pytest.mark.realtime]

ROOT = Path(__file__).resolve().parent.parent
MATRIX = runpy.run_path(str(ROOT / 'scripts' / 'fault_matrix.py'))
DT_S = MATRIX['DT_S']
SPEED = MATRIX['SPEED']
STATION = TankStation(1, LineParams())
#: One PI integral increment for a 5 cm level error [kg/min]: |Kc| dt / tau_I |e|.
PI_INCREMENT = abs(STATION.kc) * DT_S / 60.0 / STATION.tau_i_min * 0.05
#: What a killed recorder may lose: its --max-cache-duration (2 s) and one wake-up (0.1 s).
RECORDER_FLUSH_S = 2.1


@pytest.fixture(scope='module')
def work(tmp_path_factory):
    return tmp_path_factory.mktemp('fault_matrix')


@pytest.fixture(scope='module')
def domain_id():
    from ros2_lite.api.domain import unique_domain_id
    return unique_domain_id()


@pytest.fixture(scope='session')
def references_dir(tmp_path_factory, worker_id):
    """Where the fault-free runs are: one per reference for the whole run. Under
    pytest-xdist the workers share the run's base directory, and the first worker that
    needs a reference makes it while the others wait on its lock."""
    base = tmp_path_factory.getbasetemp()
    return base if worker_id == 'master' else base.parent


def reference_for(node, references_dir, domain_id):
    reference = MATRIX['reference_of'](node)
    work = references_dir / f'fault_matrix_reference_{reference}'
    work.mkdir(exist_ok=True)
    with open(work / 'lock', 'w') as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        done = work / 'done.json'
        if not done.exists():
            out, _ = MATRIX['run_case'](node, None, work, domain_id)
            done.write_text(json.dumps(str(out)))
        return Path(json.loads(done.read_text()))


@pytest.mark.parametrize('case', MATRIX['CASES'])
def test_fault_matrix_row(case, work, domain_id, references_dir):
    node, fault = case.split(':')
    plc = node == MATRIX['PLC']
    if plc and fault == 'cut':
        from netns_helpers import unavailable
        if unavailable():
            pytest.skip(f'the PLC\'s network cut needs a network namespace: {unavailable()}')
    reference = reference_for(node, references_dir, domain_id)
    out, timing = MATRIX['run_case'](node, fault, work, domain_id)
    row = MATRIX['measure'](node, fault, out, timing, reference)
    print(json.dumps(row))
    assert row['samples'] == MATRIX['steps_of'](node), row
    if plc:
        # The samples the PLC's clock passed while the link was down: the outage, and up to
        # the client's 2 s read timeout (PlcLink.timeout_s) before it opens a new session.
        outage = MATRIX['CUT_SAMPLES'] if fault == 'cut' else MATRIX['STOP_SAMPLES']
        assert row['skipped_samples'] <= outage + 2.0 * SPEED / DT_S, row
    else:
        assert row['skipped_samples'] == 0, f'{case}: the record misses samples: {row}'
    processes = json.loads((out / 'processes.json').read_text())
    for name in [] if plc else node.split('+'):
        assert processes[name]['restarts'] == (1 if fault == 'kill' else 0), processes

    # Every node beats, the recorder too: every loss is reported, and the node seen back.
    assert row['detected_samples'] is not None, f'{case}: the loss was never reported'
    assert row['detected_samples'] <= 2, row
    assert row['detection_ms'] <= 500.0, row
    assert row['recovered_samples'] is not None, f'{case}: never seen healthy again'
    # A hang or a cut of the PLC outlasts its watchdog, which closes every valve; the line's
    # return rewrites its setpoints and samples the PLC once it delivers them again
    # (plc_io.ReturnHold): bumpless, as any node's return.
    if node != 'bag_record':
        assert row['resume_flow_jump_kg_min'] <= \
            row['resume_flow_jump_fault_free_kg_min'] + PI_INCREMENT, row

    assert not row['overflow_events'], row
    assert row['tpm_response_min'] is not None, f'{case}: the TPM did not move to the plug'
    final = row['final_flows_kg_min']
    assert final[-1] == pytest.approx(3500.0, abs=1e-6), row
    assert max(abs(q - 3500.0) for q in final) <= 100.0, f'{case}: not at capacity: {final}'
    assert row['max_level_dev_vs_fault_free_m'] <= 0.1, row

    if node == 'bag_record' and fault == 'kill':
        assert row['bag_missing_samples'] <= RECORDER_FLUSH_S * SPEED / DT_S + 1, row
    else:
        assert row['bag_missing_samples'] == 0, row

    if node.startswith('src_tank_') and '+' not in node:
        stale = row['stale_setpoint_samples']
        own = contract.owned_flows(int(node.rsplit('_', 1)[1]), len(stale) - 1)
        assert min(stale[j] for j in own) >= 2, row
        assert all(stale[j] < min(stale[k] for k in own)
                   for j in range(len(stale)) if j not in own), f'a neighbour stalled: {row}'
    if 'mpc' in node.split('+'):
        assert row['fallback_structure'] == contract.DEFAULT_FALLBACK, row
        assert row['fallback_samples'] <= 3, row
        assert not row['back_to_mpc'], f'back to the MPC without a command: {row}'
