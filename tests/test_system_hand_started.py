"""A line started by hand, as the README shows, has the fault tolerance of run_system's.

Every node is started here with ``ros2 run`` and the shipped parameter file
(``src/tank_plant/config/src_tracking.yaml``), the plant in real time at x30, three stations
and a standby for station 2 (``-p tank:=2 -p role:=standby``): no node is given a deadline
(``neighbour_timeout_s``, ``takeover_s``); each derives them from the plant's pace
(tank_msgs_py.pace). Station 2 is killed with SIGKILL at the line's steady state and not
restarted. From the setpoints on the wire (their layout names the publisher):

* station 1, whose inlet demand waits on station 2's, answers every sample after the kill (it
  takes station 2's substitute after half a sample instead of waiting for it);
* station 2's standby drives q2 within 2 samples of the kill.
"""
from pathlib import Path
import signal

from std_msgs.msg import Float64MultiArray

from system_helpers import LevelsWatcher, node_process
from tank_msgs_py import codec, contract, redundancy
from tank_msgs_py.ros_messages import publisher_of_msg
from tank_msgs_py.ros_qos import topic_qos
from tank_plant.model import LineParams
import pytest

pytestmark = [pytest.mark.slow, pytest.mark.realtime]

SPEED = 30.0
DT_S = 10.0
CONFIG = Path(__file__).resolve().parent.parent / 'src' / 'tank_plant' / 'config' / \
    'src_tracking.yaml'
LIMITS = codec.LineLimits.of(LineParams())
STANDBY = redundancy.member_name('src_tank_2', redundancy.STANDBY)
#: Wall seconds for the hand-started line to be up and answering (discovery, imports).
UP_S = 120.0
#: Samples followed after the kill.
AFTER_SAMPLES = 12


class SetpointsWatcher(LevelsWatcher):
    """LevelsWatcher that keeps, per sample, the publishers of each first flow index."""

    def __init__(self):
        super().__init__()
        self.answers = {}       # {t_s: {first_flow_index: {publisher}}}

        def on_setpoints(msg):
            t_s, first, _flows = codec.unpack_setpoints(msg.data, LIMITS)
            self.answers.setdefault(t_s, {}).setdefault(first, set()).add(
                publisher_of_msg(msg))
        self.node.create_subscription(Float64MultiArray, contract.FLOW_SETPOINTS,
                                      on_setpoints, topic_qos(contract.FLOW_SETPOINTS))

    def answered_by(self, t_s, first):
        return self.answers.get(t_s, {}).get(first, set())


def test_hand_started_line_a_killed_station_stalls_no_neighbour_and_its_standby_drives(
        tmp_path):
    def ros2_run(name, package, executable, **parameters):
        """`ros2 run package executable --ros-args --params-file CONFIG -p ...`."""
        overrides = [a for key, value in parameters.items() for a in ('-p', f'{key}:={value}')]
        return node_process(name, package, executable, {}, tmp_path,
                            ['--params-file', str(CONFIG)] + overrides)

    nodes = [ros2_run('plant', 'tank_plant', 'plant_node', speed=SPEED),
             ros2_run('supervisor', 'tank_supervisor', 'supervisor_node')]
    nodes += [ros2_run(f'src_tank_{i}', 'tank_src_controllers', 'src_node', tank=i)
              for i in (1, 2, 3)]
    nodes.append(ros2_run(STANDBY, 'tank_src_controllers', 'src_node', tank=2,
                          structure='src_tracking', tau_c_min=3.0, role=redundancy.STANDBY))
    station_2 = nodes[3]
    watcher = SetpointsWatcher()
    try:
        for node in nodes:
            node.start()

        def steady():
            """Every station (and the standby's partner) answering, and the standby known."""
            stamps = sorted(watcher.answers)[-3:]
            return len(stamps) == 3 and all(
                watcher.answered_by(t, 0) and watcher.answered_by(t, 2) and
                watcher.answered_by(t, 3) for t in stamps)
        assert watcher.spin_until(steady, UP_S), \
            f'the hand-started line never answered: {[n.output()[-800:] for n in nodes]}'
        # The standby looks for its partner in the graph: a few samples more.
        t_kill_after = max(watcher.stamps) + 5 * DT_S
        assert watcher.wait_until(t_kill_after, 30.0)
        kill_t_s = max(watcher.stamps)
        station_2.send_signal(signal.SIGKILL)
        assert watcher.wait_until(kill_t_s + (AFTER_SAMPLES + 1) * DT_S, 60.0), \
            "the plant stopped"
    finally:
        watcher_answers = dict(watcher.answers)
        watcher.close()
        for node in nodes:
            node.stop()
    after = [kill_t_s + k * DT_S for k in range(1, AFTER_SAMPLES + 1)]
    unanswered = [t for t in after if 'src_tank_1' not in watcher_answers.get(t, {}).get(0, ())]
    assert not unanswered, f'station 1 stalled behind the dead station 2 at t = {unanswered} s'
    taken = [t for t in after if STANDBY in watcher_answers.get(t, {}).get(2, ())]
    assert taken, f'{STANDBY} never drove q2 after the kill at t = {kill_t_s:g} s'
    samples = round((taken[0] - kill_t_s) / DT_S)
    assert samples <= 2, f'{STANDBY} drove q2 {samples} samples after the kill'
    assert all(STANDBY in watcher_answers.get(t, {}).get(2, ()) for t in after[2:]), \
        'the standby did not keep driving q2'
