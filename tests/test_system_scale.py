"""A line of MAX_TANKS tanks on one host: 53 processes discover each other, stay on localhost.

rmw_fastrtps's ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST announces a participant to the ports of
participant indices 0..31 only, so beyond ~30 tanks two stations never matched and the plant
timed out at the first sample. ros2_lite.api.ament.ros_environment gives every process the
project's Fast DDS profile instead (same set-up, 120 indices). Truth for the run: simulate.py,
equal to 1e-9 as in test_system_lockstep.py; the plug falls inside the short run.
"""
import sys
import textwrap

import numpy as np
from ros2_lite.api.graph import wait_for
from tank_launch.processes import ManagedProcess

from system_helpers import assert_records_equal, env, PATIENT_LOCKSTEP, PATIENT_LOCKSTEP_WAIT_S, \
    read_record, run_script
from tank_msgs_py.param_table import MAX_TANKS
import pytest

pytestmark = pytest.mark.slow


def test_max_tanks_line_in_lockstep_equals_in_process(tmp_path):
    scenario = tmp_path / 'plug_early.yaml'
    scenario.write_text('name: plug_early\nevents:\n'
                        '  - {t_min: 2, kind: flow_max, target: 3, value: 3500}\n')
    args = ['--structure', 'src_tracking', '--scenario', scenario, '--tanks', MAX_TANKS,
            '--duration', 5, '--no-plot']
    run_script('run_system.py', *args, *PATIENT_LOCKSTEP, '--out', tmp_path / 'system',
               timeout_s=PATIENT_LOCKSTEP_WAIT_S)
    run_script('simulate.py', *args, '--out', tmp_path / 'sim')
    system = read_record(tmp_path / 'system' / 'timeseries.csv')
    assert len(system) == 30, '5 min of 10 s samples'
    assert_records_equal(system, read_record(tmp_path / 'sim' / 'timeseries.csv'), atol=1e-9,
                         what=f'N = {MAX_TANKS}')
    q0 = np.array(system.flows)[:, 0]
    assert q0[0] == 4500.0 and q0[-1] < 4500.0, 'the TPM moved after the plug'


PARTICIPANT = textwrap.dedent('''\
    import rclpy
    rclpy.init()
    node = rclpy.create_node('isolation_probe')
    print('ready', flush=True)
    while rclpy.ok():
        rclpy.spin_once(node, timeout_sec=0.1)
    ''')


def bound_udp_ports():
    ports = set()
    for table in ('/proc/net/udp', '/proc/net/udp6'):
        with open(table) as lines:
            next(lines)
            ports |= {int(line.split()[1].rsplit(':', 1)[1], 16) for line in lines}
    return ports


def test_localhost_discovery_binds_no_multicast_port(tmp_path):
    """The profile is in force: unicast discovery ports bound, the domain's multicast one not.

    Were the profile not loaded, Fast DDS would fall back silently to multicast discovery on
    every interface (port 7400 + 250 * domain), reaching beyond this machine.
    """
    ros_env = env()
    base = 7400 + 250 * int(ros_env['ROS_DOMAIN_ID'])
    unicast = set(range(base + 10, base + 250, 2))
    probe = ManagedProcess('probe', [sys.executable, '-c', PARTICIPANT], ros_env,
                           tmp_path / 'probe.log')
    with probe:
        assert probe.wait_for_output(r'^ready$', 30), probe.output()
        assert wait_for(lambda: bound_udp_ports() & unicast, timeout_s=10.0), 'no unicast port'
        assert base not in bound_udp_ports()
