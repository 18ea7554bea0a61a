"""The line against a PLC over OPC UA (issue 18; docs/plant_io.md): the PLC simulator at
60x, the plant node as its I/O driver (backend opcua), run_system.py --plant.

Truth is the in-process simulator on the same scenario (scripts/simulate.py: the same
model, integrated in lockstep). The PLC runs free, so the runs cannot be equal sample by
sample; the tolerances and why:

* a setpoint acts when its write lands, a few wall ms after the sample (at 60x, a few
  simulated seconds of a 10 s sample), and a plug acts at its exact time on the PLC: the
  levels may differ by a fraction of the in-process transient; 0.05 m is the issue's bound,
  a tenth of the 0.5 m deviation from setpoint at which the alarm system speaks
  (docs/alarms.md, ``deviation``);
* the TPM's move is read from the recorded flows, so it may come a sample later than in
  process when a sample is skipped or late: 2 samples;
* no node exits or is restarted; the line's health may see a node's heartbeat late on a
  loaded machine (STALE after 0.2 s at 60x) if it is OK again within those 2 samples;
* the final flows are the plugged pipe's capacity, 3500 kg/min, to 20 kg/min after 75 min:
  the in-process line is there to 11 kg/min by then (the MPC, which returns the levels to
  their setpoints slowly; src_tracking to 1 kg/min).

The faults: the PLC killed and restarted (its state kept in --state), and the network to it
cut for 10 samples (network namespaces: skipped with the reason without root).
"""
import json
import re
import signal
import sys
import time

import numpy as np
from numpy.testing import assert_allclose
import pytest

from netns_helpers import HostNetwork, unavailable
from plc_helpers import (client_certificate, OPERATOR_ENV, plc_sim, read_values, session,
                         setpoint_names, VIEWER, VIEWER_PASSWORD)
from system_helpers import env, finish, LevelsWatcher, read_record, run_script, SCRIPTS, \
    start_system
from ros2_lite.api.domain import unique_domain_id
from tank_launch.processes import ManagedProcess
from tank_msgs_py import contract

pytestmark = [pytest.mark.slow, pytest.mark.realtime]

SPEED = 60.0
DT_S = 10.0
PERIOD_S = DT_S / SPEED
DURATION_MIN = 75
PLUG_KG_MIN = 3500.0
LEVEL_TOL_M = 0.05
TPM_TOL_SAMPLES = 2
#: How long a node's heartbeat may be seen late before it counts as a fault [samples].
LATE_HEARTBEAT_SAMPLES = 2
FINAL_TOL_KG_MIN = 20.0
CREDENTIALS = OPERATOR_ENV


def plc_for(tmp_path, *args, prefix=()):
    """A PLC simulator on q3_plug's physics at 60x that trusts the plant node."""
    sim = plc_sim(tmp_path / 'plc', '--speed', SPEED, '--scenario', 'q3_plug',
                  '--wait-for-client', *args, prefix=prefix)
    sim.trust_plant(tmp_path / 'plant_pki')
    return sim


def metrics_of(out):
    return next(iter(json.loads((out / 'metrics.json').read_text()).values()))


def in_process(tmp_path, structure, *extra, duration_min=DURATION_MIN):
    out = tmp_path / 'in_process'
    run_script('simulate.py', '--structure', structure, '--scenario', 'q3_plug', '--duration',
               duration_min, '--out', out, '--no-plot', *extra)
    return read_record(out / 'timeseries.csv'), metrics_of(out)


def levels_by_time(record):
    return {round(t * 60.0 / DT_S): np.array(h) for t, h in zip(record.t_min, record.levels)}


def heartbeat_seen_late(fault) -> bool:
    """A fault of the line's health that was only a heartbeat seen late: the node never
    exited nor was restarted, and was OK again within LATE_HEARTBEAT_SAMPLES samples.

    STALE comes after 0.2 s without a beat at 60x (docs/deployment.md, "Faults"): on this
    2-core machine, beside the niced test batch, three nodes of one run were once STALE
    together for one sample and OK at the next (a stall of the machine, not of the control).
    The record's checks below are what this test is about.
    """
    recovered = fault['recovered_t_min']
    return (not fault['exited'] and fault['restarted_t_min'] is None and recovered is not None
            and recovered - fault['lost_t_min'] <= LATE_HEARTBEAT_SAMPLES * DT_S / 60.0 + 1e-9)


@pytest.mark.parametrize('structure', ['src_tracking', 'mpc'])
@pytest.mark.parametrize('measured', [True, False], ids=['measured', 'unmeasured'])
def test_same_control_as_the_simulated_plant(tmp_path, structure, measured):
    extra = () if measured else ('--unmeasured',)
    with plc_for(tmp_path) as plc:
        proc, out, console = start_system(
            tmp_path, structure, DURATION_MIN, '--plant', plc.endpoint, '--plant-pki',
            tmp_path / 'plant_pki', *extra, speed=SPEED, environ=CREDENTIALS)
        code, text = finish(proc, console, tmp_path, timeout_s=600)
    assert code == 0, text
    ours, metrics = read_record(out / 'timeseries.csv'), metrics_of(out)
    ref, ref_metrics = in_process(tmp_path, structure, *extra)
    what = f'{structure}, {"measured" if measured else "unmeasured"} plug'

    assert not [f for f in metrics['faults'] if not heartbeat_seen_late(f)], \
        f'{what}: {metrics["faults"]}'
    assert metrics['overflow_events'] == [] and metrics['dry_events'] == []
    assert_allclose(metrics['final_flows_kg_min'], [PLUG_KG_MIN] * 4, atol=FINAL_TOL_KG_MIN,
                    err_msg=f'{what}: the final flows are the plugged capacity')
    dt_min = DT_S / 60.0
    assert abs(metrics['tpm_response_min'] - ref_metrics['tpm_response_min']) <= \
        TPM_TOL_SAMPLES * dt_min + 1e-9, \
        f'{what}: TPM moves after {metrics["tpm_response_min"]} min, in process after ' \
        f'{ref_metrics["tpm_response_min"]} min'
    mine, theirs = levels_by_time(ours), levels_by_time(ref)
    common = sorted(set(mine) & set(theirs))
    assert len(common) >= 0.95 * len(theirs), f'{what}: {len(common)} of {len(theirs)} samples'
    worst = max(np.abs(mine[k] - theirs[k]).max() for k in common)
    assert worst <= LEVEL_TOL_M, f'{what}: levels {worst:.4f} m from the in-process run'


def test_a_viewer_cannot_drive_the_line(tmp_path):
    """Signed in as a viewer, the plant node reads the PLC but every setpoint write is
    refused: its log and heartbeat name the setpoint nodes and BadUserAccessDenied, the run
    lists the plant as a fault, and the PLC's setpoints stay what they were."""
    # Its clock runs from its start (no client's write will start it): the line joins it a
    # few seconds later and runs to 30 min on it.
    sim = plc_sim(tmp_path / 'plc', '--speed', SPEED, '--scenario', 'q3_plug',
                  '--watchdog-s', '1000')
    sim.trust_plant(tmp_path / 'plant_pki')
    viewer = {'TANK_PLC_USER': VIEWER, 'TANK_PLC_PASSWORD': VIEWER_PASSWORD}
    with sim:
        proc, out, console = start_system(
            tmp_path, 'src_tracking', 30, '--plant', sim.endpoint, '--plant-pki',
            tmp_path / 'plant_pki', speed=SPEED, environ=viewer)
        code, text = finish(proc, console, tmp_path, timeout_s=300)
        cert, key = client_certificate(tmp_path / 'reader')
        sim.trust(cert)

        async def body(client, ns):
            return await read_values(client, ns, setpoint_names(4))
        setpoints = session(sim.endpoint, cert, key, body, user=VIEWER,
                            password=VIEWER_PASSWORD)
    assert setpoints == [4500.0] * 4, 'the PLC kept its own setpoints'
    plant_log = (out / 'logs' / 'src_tracking_plant.log').read_text()
    assert re.search(r'refused the setpoint write to ns=\d+;s=TankLine\.Flow0\.Setpoint.*'
                     r'BadUserAccessDenied', plant_log), plant_log[-3000:]
    assert code == 0, text
    assert 'plant' in [f['node'] for f in metrics_of(out)['faults']], \
        'the plant (its PLC refusing the line) is a fault of the run'


def plc_faults(metrics):
    return [f for f in metrics['faults'] if f['node'] == 'plc']


def test_plc_killed_and_restarted(tmp_path):
    """Killed at 20 min (the line mid-transient after the 10 min plug), restarted from its
    state file 8 samples later. Detected within 2 samples; no sample published while it is
    gone (the stations hold); the PLC comes back in its safe state and the line's first
    write is the flows it last applied (bumpless); the run ends as a fault-free one."""
    watcher = LevelsWatcher(topics=(contract.DIAGNOSTICS,))
    sim = plc_for(tmp_path, '--state', tmp_path / 'plc_state.json')
    try:
        with sim:
            proc, out, console = start_system(
                tmp_path, 'src_tracking', 40, '--plant', sim.endpoint, '--plant-pki',
                tmp_path / 'plant_pki', speed=SPEED, environ=CREDENTIALS)
            assert watcher.wait_until(20 * 60.0, 300.0, proc), 'the line never reached 20 min'
            before = max(watcher.stamps)
            killed_s = time.monotonic()
            sim.process.send_signal(signal.SIGKILL)
            sim.process.wait(10.0)
            outage_end = killed_s + 8 * PERIOD_S
            watcher.spin_until(lambda: time.monotonic() >= outage_end, 30.0)
            during = [t for t in watcher.stamps if t > before]
            sim.start()
            code, text = finish(proc, console, tmp_path, timeout_s=300)
        assert code == 0, text
    finally:
        watcher.close()
    assert during == [], f'samples published while the PLC was dead: {during}'
    metrics = metrics_of(out)
    faults = plc_faults(metrics)
    assert len(faults) == 1 and faults[0]['recovered_t_min'] is not None, metrics['faults']
    latency_s = faults[0]['detected_monotonic_s'] - killed_s
    assert latency_s <= 2 * PERIOD_S, f'detected {latency_s:.3f} s after the kill'
    assert not [f for f in metrics['faults'] if f['node'] != 'plc'], \
        'only the PLC is a fault: the plant node beat throughout'
    assert 'restored from' in sim.log() and 'mode run' in sim.log(), sim.log()
    record = read_record(out / 'timeseries.csv')
    t_s = np.array(record.t_min) * 60.0
    flows = np.array(record.flows)
    last = int(np.searchsorted(t_s, before, side='right')) - 1
    # Bumpless: the first flows after the return are the flows before the loss, give or
    # take one sample's controller move (what a fault-free sample may move them by).
    moves = np.abs(np.diff(flows[last - 10:last + 1], axis=0)).max()
    jump = np.abs(flows[last + 1] - flows[last]).max()
    assert jump <= max(moves, 1.0) + 1e-6, \
        f'a {jump:.1f} kg/min jump at the return; fault-free moves {moves:.1f} kg/min'
    assert metrics['overflow_events'] == [] and metrics['dry_events'] == []
    assert_allclose(metrics['final_flows_kg_min'], [PLUG_KG_MIN] * 4, atol=FINAL_TOL_KG_MIN)


@pytest.mark.netns
def test_network_to_the_plc_cut_for_ten_samples(tmp_path):
    """The PLC in one network namespace, the line in another; the PLC's link cut at the
    bridge for 10 samples after 20 min. The PLC's watchdog (0.5 s: 3 samples) closes its
    valves; the line sees the PLC lost and back, and recovers without overflow."""
    why = unavailable()
    if why:
        pytest.skip(why)
    plc_ip, line_ip = '10.231.0.2', '10.231.0.3'
    out = tmp_path / 'run'
    with HostNetwork({'plc': plc_ip, 'line': line_ip}) as network:
        sim = plc_for(tmp_path, '--watchdog-s', '0.5', '--host', plc_ip,
                      prefix=network.command('plc', []))
        try:
            sim.start()
            cmd = network.command('line', [
                sys.executable, str(SCRIPTS / 'run_system.py'), '--structure', 'src_tracking',
                '--scenario', 'q3_plug', '--duration', '50', '--speed', str(SPEED), '--out',
                str(out), '--no-plot', '--domain-id', str(unique_domain_id()),
                '--plant', sim.endpoint, '--plant-pki',
                str(tmp_path / 'plant_pki')])
            with ManagedProcess('line', cmd, {**env(), **CREDENTIALS},
                                tmp_path / 'console.txt') as line:
                # The line runs in its namespace, out of this process's DDS reach: its
                # progress lines (every 5 s) say when it is past 20 min.
                assert line.wait_for_output(r't = ([2-9]\d|\d{3,})/50 min', 300), \
                    line.output()
                network.cut('plc')
                time.sleep(10 * PERIOD_S)       # the outage itself: a duration, not a wait
                network.heal('plc')
                code = line.wait(300)
        finally:
            sim.stop()
    text = (tmp_path / 'console.txt').read_text()
    assert code == 0, text
    assert 'watchdog: no setpoint write' in sim.log(), sim.log()
    metrics = metrics_of(out)
    faults = plc_faults(metrics)
    assert faults and all(f['recovered_t_min'] is not None for f in faults), metrics['faults']
    assert 'mode run' in sim.log().split('watchdog: no setpoint write')[1], \
        'the line\'s first write after the cut brings the PLC out of its safe state'
    # Recovered: the line's first sample after the cut is a scan on its rewritten setpoints
    # (plc_io.ReturnHold), and the stations bring the levels back; nothing overflows or
    # runs dry.
    assert metrics['overflow_events'] == [] and metrics['dry_events'] == []
    assert max(metrics['max_abs_level_dev_m']) < 0.5, 'no deviation alarm (docs/alarms.md)'
    assert_allclose(metrics['final_levels_m'], [4.0] * 3, atol=0.1,
                    err_msg='the levels back near their setpoints by the end')
