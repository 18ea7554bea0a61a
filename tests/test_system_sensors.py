"""Real sensors over DDS: lockstep runs with noise and failed transmitters equal the simulator.

Truth: simulate.py runs the same pure core in one process (tests/test_core_sensors.py checks
that core against the filter's algebra and physics). Equality to 1e-9 on every column, the
readings included, means the plant's transmitters, the levels topic's per-tank quality and
the stations' and MPC's estimates are the same over DDS as in process; the stations' heartbeat
names the tank and the mode of a failed transmitter on /diagnostics.
"""
import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from system_helpers import assert_records_equal, env, read_record, run_script, SCRIPTS

pytestmark = [pytest.mark.slow, pytest.mark.realtime]

CASES = [
    # scenario, structures (first, compared), minutes: the fault and the return to ok.
    ('q3_plug_sensor_stuck', ('src_tracking', 'src_bias', 'mpc'), 100),
    ('throughput_up_sensor_frozen', ('src_tracking', 'src'), 70),
    ('q3_plug_noise', ('src_tracking', 'mpc'), 40),
]


@pytest.mark.parametrize('scenario, structures, minutes', CASES)
def test_lockstep_with_sensor_faults_and_noise_equals_in_process(tmp_path, scenario,
                                                                 structures, minutes):
    args = ['--structure', structures[0], '--compare', ','.join(structures[1:]),
            '--scenario', scenario, '--duration', minutes, '--no-plot']
    run_script('run_system.py', *args, '--out', tmp_path / 'system', timeout_s=900)
    run_script('simulate.py', *args, '--out', tmp_path / 'sim', timeout_s=900)
    for j, structure in enumerate(structures):
        name = 'timeseries.csv' if j == 0 else f'timeseries_{structure}.csv'
        system = read_record(tmp_path / 'system' / name)
        sim = read_record(tmp_path / 'sim' / name)
        assert len(system) == minutes * 6
        what = f'{structure} on {scenario}'
        assert_records_equal(system, sim, atol=1e-9, what=what)
        np.testing.assert_allclose(np.array(system.measured_levels),
                                   np.array(sim.measured_levels), rtol=0, atol=1e-9,
                                   err_msg=f'{what}: the readings')
    if scenario == 'q3_plug_sensor_stuck':
        readings = np.array(read_record(tmp_path / 'system' / 'timeseries.csv').measured_levels)
        assert (readings[181:541, 1] == 0.0).all(), 'tank 2 read 0 m from the fault on'
        assert (readings[541:, 1] > 3.5).all(), 'and its level again after the return'


def test_stations_name_the_failed_transmitter_on_diagnostics(tmp_path):
    """A run with tank 2's transmitter stuck (real time at x60, so that the heartbeats, every
    0.05 s of wall time, see the 4 s of the fault): /diagnostics carries station 2's WARN
    naming tank 2 and the mode, with its reading_mode value, and no other station's."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from ros2_lite.api.domain import unique_domain_id
    from tank_msgs_py import contract
    from tank_msgs_py.ros_qos import topic_qos
    from tank_msgs_py.ros_diagnostics import status_level

    context = Context()
    rclpy.init(context=context, domain_id=unique_domain_id())
    node = rclpy.create_node('diagnostics_watcher', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    seen = []

    def on_diagnostics(msg):
        for status in msg.status:
            level = status_level(status)
            values = {kv.key: kv.value for kv in status.values}
            seen.append((status.name, level, status.message, values.get('reading_mode')))
    node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS, on_diagnostics,
                             topic_qos(contract.DIAGNOSTICS))
    scenario = tmp_path / 'stuck.yaml'
    scenario.write_text('events:\n'
                        '  - {t_min: 1, kind: flow_max, target: 3, value: 3500}\n'
                        '  - {t_min: 2, kind: sensor, target: 2, mode: stuck, value: 0.0}\n'
                        '  - {t_min: 6, kind: sensor, target: 2, mode: ok}\n')
    cmd = [sys.executable, str(SCRIPTS / 'run_system.py'), '--structure', 'src_tracking',
           '--scenario', str(scenario), '--duration', '8', '--realtime', '--speed', '60',
           '--no-plot', '--domain-id', str(unique_domain_id()), '--out', str(tmp_path / 'run')]
    proc = subprocess.Popen(cmd, env=env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)
    try:
        while proc.poll() is None:
            executor.spin_once(timeout_sec=0.02)
        output = proc.stdout.read()
        assert proc.returncode == 0, output
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)   # our own session: the group we started
            proc.wait(timeout=30)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    stuck = [s for s in seen if s[3] == 'stuck']
    assert stuck, f'no station reported a stuck reading in {len(seen)} statuses'
    assert {s[0] for s in stuck} == {'src_tank_2'}
    assert all(s[1] == contract.WARN and 'tank 2: stuck' in s[2] for s in stuck), stuck[:3]
    metrics = json.loads((tmp_path / 'run' / 'metrics.json').read_text())
    assert not metrics['src_tracking']['overflow_events']
