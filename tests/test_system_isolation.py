"""What isolates the line (no DDS Security in these wheels): the domain and validated commands.

Truth: the in-process simulation of the same run (scripts/simulate.py). In a short lockstep
run of scripts/run_system.py (the run of tests/test_system_bad_input.py, its ARGS):

* an intruder on another ROS_DOMAIN_ID publishes valid commands that would change the line
  (a plug on q1, a lower TPM setpoint, another structure) all through the run, and no
  subscriber of the line ever matches it;
* at the same time, malformed commands on the line's own domain (bad_input's command cases,
  published by its Injector until the supervisor has refused each on /rosout);

and the record equals the in-process simulation bit for bit. The control: the same intruder
on the line's own domain does change the record (so the first run shows isolation, not
commands without effect). As in bad_input, the line is brought up held (``--hold``) and
started once the injector (and, on the line's domain, the intruder) is matched.
docs/deployment.md, "Security", says what this covers.
"""
import numpy as np
import rclpy
from rclpy.context import Context
from std_msgs.msg import Float64, Float64MultiArray, String

from ros2_lite.api.domain import another_domain_id, unique_domain_id
from system_helpers import assert_records_equal, read_record, run_script
from tank_msgs_py import contract
from tank_msgs_py.ros_qos import topic_qos
from test_system_bad_input import ARGS, CASES, group_of, injected_run, make_message
import pytest

pytestmark = pytest.mark.slow

#: Valid commands that change the run of ARGS (src_tracking, q3 plug) at once.
INTRUSIONS = [(contract.CMD_FLOW_MAX, Float64MultiArray, [1.0, 2000.0]),
              (contract.CMD_TPM_SETPOINT, Float64, 3000.0),
              (contract.CMD_STRUCTURE, String, 'src')]


class Intruder:
    """Publishes INTRUSIONS on ``domain_id`` as fast as it spins (all when ``wait_match``
    is false; else only once the line's supervisor has matched each publisher)."""

    def __init__(self, domain_id, wait_match):
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node('intruder', context=self.context)
        self.wait_match = wait_match
        self.publishers = [(self.node.create_publisher(t, topic, topic_qos(topic)), t, data)
                           for topic, t, data in INTRUSIONS]
        self.sent = 0
        self.most_matched = 0   # the most subscribers any intruding publisher ever had

    def matched(self):
        """Ready: every publisher matched (on the line's domain), or not waited for."""
        return not self.wait_match or all(p.get_subscription_count() > 0
                                          for p, _t, _d in self.publishers)

    def publish(self):
        for publisher, msg_type, data in self.publishers:
            matched = publisher.get_subscription_count()
            self.most_matched = max(self.most_matched, matched)
            if matched or not self.wait_match:
                publisher.publish(make_message(msg_type, data))
                self.sent += 1

    def close(self):
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def run_with(tmp, intruder_domain):
    """bad_input's held run of ARGS with its command cases and the intruder; what happened."""
    intruder = Intruder(intruder_domain, wait_match=intruder_domain == unique_domain_id())
    try:
        run = injected_run(tmp, [c for c in CASES if group_of(c[0]) == 'commands'], intruder)
    finally:
        intruder.close()
    assert run['returncode'] == 0, f'run failed ({run["returncode"]}):\n{run["output"]}'
    return run['record'], intruder, run['injector']


def test_another_domain_and_malformed_commands_change_nothing(tmp_path):
    run_script('simulate.py', *ARGS, '--out', tmp_path / 'sim')
    clean = read_record(tmp_path / 'sim' / 'timeseries.csv')
    record, intruder, injector = run_with(tmp_path, another_domain_id())
    assert intruder.sent > 0
    assert intruder.most_matched == 0, 'a subscriber on the line matched the other domain'
    unsent = [case for case, n in injector.sent.items() if n == 0]
    assert not unsent, f'malformed commands never matched by the supervisor: {unsent}'
    unrefused = sorted(set(injector.sent) - set(injector.refusals))
    assert not unrefused, f'malformed commands the supervisor did not report: {unrefused}'
    assert_records_equal(record, clean, atol=0.0,
                         what=f'run with {intruder.sent} intrusions from domain '
                              f'{another_domain_id()} and malformed commands')


def test_the_same_commands_on_the_lines_domain_do_change_it(tmp_path):
    run_script('simulate.py', *ARGS, '--out', tmp_path / 'sim')
    clean = read_record(tmp_path / 'sim' / 'timeseries.csv')
    record, intruder, _ = run_with(tmp_path, unique_domain_id())
    assert intruder.sent > 0, 'the supervisor never matched the intruder on its own domain'
    assert len(record) == len(clean)
    q0 = np.array(record.flows)[:, 0]
    q0_clean = np.array(clean.flows)[:, 0]
    # The TPM setpoint of 3000 kg/min (or the q1 plug at 2000) bounds the inflow.
    assert np.abs(q0 - q0_clean).max() > 500.0, (
        f'the commands on the line\'s domain changed q0 by at most '
        f'{np.abs(q0 - q0_clean).max():.1f} kg/min')
