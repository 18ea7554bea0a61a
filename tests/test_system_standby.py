"""Hot standby in real time (x30): a primary killed, its standby takes over, no split brain.

Each case runs scripts/run_system.py --standby (every station, or the MPC, with a
``<name>_standby`` member, role:=standby), kills the primary with SIGKILL while the line is at
its steady state, and checks from the data: who published each sample's setpoints (their
layout names the publisher), the plant's count of samples whose setpoints came from two
publishers (metrics.json ``conflicting_setpoint_samples``, 0 throughout), the takeover
latency in samples and wall ms, the respawned primary back as standby (silent until a drive
command names it, then driving again), and no flow move at the switch larger than one PI
integral increment for a 5 cm error (the line is at rest there: the fault-free flows do not
move at all).
"""
import json
import signal
import time

from diagnostic_msgs.msg import DiagnosticArray
from std_msgs.msg import Float64MultiArray, String

from system_helpers import (drivers_in_time, finish, LevelsWatcher, read_record, signal_node,
                            start_system)
from test_fault_matrix import PI_INCREMENT
from tank_msgs_py import codec, contract, redundancy
from tank_msgs_py.contract import Structure
from tank_msgs_py.ros_messages import publisher_of_msg
from tank_msgs_py.ros_qos import topic_qos
from tank_plant.model import LineParams
import pytest

pytestmark = [pytest.mark.slow, pytest.mark.realtime]

DT_S = 10.0
LIMITS = codec.LineLimits.of(LineParams())

KILL_T_S = 120.0
#: The pairs run at x30 (a sample every 333 ms). A driver must answer within its fence, half
#: the takeover time (0.3 of a sample: 50 ms at x60), and on this 2-core machine the MPC
#: answers 52-63 ms after its inputs at x60 (solve 17 ms median, the rest transport and
#: scheduling with 10 processes): at x60 its members hand the valves back and forth at every
#: slow sample. And a respawned station took 4-6.5 s of wall time here under load: at x60
#: that is up to 39 samples, and the hand-back (once it is up and discovered) ran into the
#: end of the 12 min run.
PAIR_SPEED = 30.0


class SetpointWatcher(LevelsWatcher):
    """LevelsWatcher that also records who published each sample's setpoints, and when."""

    def __init__(self):
        super().__init__()
        #: {t_s: [(publisher, first_flow_index, wall monotonic receipt time)]}
        self.setpoints = {}
        self.messages = []
        self.codes = {}
        self.drive = self.node.create_publisher(String, contract.CMD_DRIVE,
                                                topic_qos(contract.CMD_DRIVE))

        def on_setpoints(msg):
            t_s, first, flows = codec.unpack_setpoints(msg.data, LIMITS)
            self.setpoints.setdefault(t_s, []).append(
                (publisher_of_msg(msg), first, time.monotonic()))
            self.messages.append((t_s, first, len(flows), publisher_of_msg(msg),
                                  time.monotonic()))

        self.levels_at = {}

        def on_levels(msg):
            self.levels_at.setdefault(msg.data[0], time.monotonic())

        def on_conditions(msg):
            t_s, c = codec.unpack_conditions(msg.data, LIMITS)
            self.codes[t_s] = c.structure
        for topic, callback in ((contract.FLOW_SETPOINTS, on_setpoints),
                                (contract.CONDITIONS, on_conditions),
                                (contract.LEVELS, on_levels)):
            self.node.create_subscription(Float64MultiArray, topic, callback, topic_qos(topic))
        #: [(wall monotonic receipt time, node name, its 'driving' value)] of every beat.
        self.beats = []

        def on_diagnostics(msg):
            for status in msg.status:
                values = {kv.key: kv.value for kv in status.values}
                self.beats.append((time.monotonic(), status.name, values.get('driving')))
        self.node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS, on_diagnostics,
                                      topic_qos(contract.DIAGNOSTICS))

    def standing_by_since(self, name, since):
        """Whether ``name`` beat after wall time ``since`` saying it does not drive."""
        return any(at > since and who == name and driving == 'False'
                   for at, who, driving in self.beats)

    def drove_after(self, name, t_s):
        """Whether ``name`` published setpoints for a sample after ``t_s``."""
        return any(t > t_s and p == name for t, entries in self.setpoints.items()
                   for p, _f, _at in entries)

    def publishers(self, first):
        """{t_s: [publishers of the setpoints starting at flow ``first``]}."""
        return {t: [p for p, f, _at in entries if f == first]
                for t, entries in sorted(self.setpoints.items())}

    def two_drivers(self):
        """Flows answered by two publishers before the next sample's levels, as this process
        saw them (the plant's own count decides; this is the figure from outside)."""
        drivers, _late = drivers_in_time(self.messages, self.levels_at, DT_S)
        return {key: p for key, p in drivers.items() if len(p) > 1}

    def first_from(self, name, first, after_t_s):
        """(t_s, receipt time) of the first setpoints from ``name`` after ``after_t_s``."""
        for t, entries in sorted(self.setpoints.items()):
            for p, f, at in entries:
                if t > after_t_s and p == name and f == first:
                    return t, at
        return None, None


def kill_and_watch(tmp_path, structure, primary, duration_min, hand_back_t_s=None,
                   speed=PAIR_SPEED):
    """Run the line with standbys, kill ``primary`` at KILL_T_S; optionally hand it back."""
    watcher = SetpointWatcher()
    proc, out, console = start_system(tmp_path, structure, duration_min, '--standby',
                                      speed=speed)
    try:
        assert watcher.wait_until(KILL_T_S, timeout_s=120, proc=proc), 'no levels'
        kill_t_s = max(watcher.stamps)
        killed_at = time.monotonic()
        pid = signal_node(out, primary, signal.SIGKILL)
        if hand_back_t_s is not None:
            assert watcher.wait_until(hand_back_t_s, timeout_s=60, proc=proc)
            # A drive command is not latched: hand back once the respawned primary beats,
            # standing by (a respawn took 4 s of wall time here under load, 25 samples).
            assert watcher.spin_until(lambda: watcher.standing_by_since(primary, killed_at),
                                      60.0), f'{primary} did not come back standing by'
            handed_at = max(watcher.stamps)

            def handed_back():
                # Again until it drives (a command is idempotent): the respawned primary's
                # subscription may not have matched this publisher yet.
                watcher.drive.publish(String(data=primary))
                watcher.wait_until(max(watcher.stamps) + DT_S, timeout_s=10, proc=proc)
                return watcher.drove_after(primary, handed_at)
            assert watcher.spin_until(handed_back, 60.0), f'{primary} never drove again'
        # Follow the run to its end (the watcher records only while it spins).
        watcher.wait_until(duration_min * 60.0 - DT_S, timeout_s=120, proc=proc)
        code, console_text = finish(proc, console, tmp_path, timeout_s=180)
    finally:
        watcher.close()
        if proc.poll() is None:         # a failed wait: stop the line (run_system stops its nodes)
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=60)
    assert code == 0, f'run_system did not survive the kill ({code}):\n{console_text}'
    processes = json.loads((out / 'processes.json').read_text())
    assert processes[primary]['restarts'] == 1 and processes[primary]['pid'] != pid
    metrics = json.loads((out / 'metrics.json').read_text())[structure]
    return watcher, out, metrics, kill_t_s, killed_at


def takeover_figures(watcher, primary, first, kill_t_s, killed_at):
    """(sample time, samples after the kill, wall ms after the kill, answer ms) of the
    standby's first answer; the answer ms count from this process's receipt of that sample's
    levels, so a stall of this process (it is one of the machine's loads) delays both ends.
    """
    standby = redundancy.member_name(primary, redundancy.STANDBY)
    t_takeover, received = watcher.first_from(standby, first, kill_t_s - DT_S)
    assert t_takeover is not None, f'{standby} never drove'
    samples = round((t_takeover - kill_t_s) / DT_S)
    wall_ms = 1000.0 * (received - killed_at)
    assert t_takeover in watcher.levels_at, f'no levels seen for sample {t_takeover}'
    answer_ms = 1000.0 * (received - watcher.levels_at[t_takeover])
    print(f'{standby}: took over at sample {samples} after the kill, {wall_ms:.0f} ms; '
          f'its answer {answer_ms:.0f} ms after that sample\'s levels')
    return t_takeover, samples, wall_ms, answer_ms


def assert_took_over_in_time(samples, wall_ms, answer_ms):
    """Within 2 samples of the kill, and the answer within the sample it answers (before
    the next sample's levels, which the plant publishes after it has applied this one's).

    Not a bar on the wall ms from the kill: they are the sample's rest, the takeover time
    and the check's period, a sample more when the primary answered the sample it was
    killed in, and another when the standby's window closes in a stall of the machine. One
    run in six here beside the quick tier (niced) saw the last: nobody answered the kill's
    sample, this process's receipts bunched, sample 1 taken over 933 ms from the kill, its
    answer 275 ms after its levels (one sample is 333 ms at x30). A bunch can put the
    answer first (a negative answer ms), which says nothing against the standby.
    """
    assert samples <= 2, (samples, wall_ms)
    assert answer_ms <= 1000.0 * DT_S / PAIR_SPEED, (samples, wall_ms, answer_ms)


def assert_no_jump(out, around_t_s, what):
    """No flow moves at the switch by more than one PI increment for a 5 cm error."""
    import numpy as np
    record = read_record(out / 'timeseries.csv')
    flows = np.array(record.flows)
    k = int(round(around_t_s / DT_S))
    jumps = np.abs(np.diff(flows[k - 2:k + 4], axis=0))
    assert jumps.max() <= PI_INCREMENT, (what, jumps.max(), PI_INCREMENT)
    return float(jumps.max())


def test_killed_primary_station_standby_takes_over_and_the_primary_returns_as_standby(
        tmp_path):
    hand_back_t_s = 6 * 60.0
    watcher, out, metrics, kill_t_s, killed_at = kill_and_watch(
        tmp_path, 'src_tracking', 'src_tank_2', 12, hand_back_t_s)
    t_takeover, samples, wall_ms, answer_ms = takeover_figures(watcher, 'src_tank_2', 2,
                                                               kill_t_s, killed_at)
    assert_took_over_in_time(samples, wall_ms, answer_ms)
    assert metrics['conflicting_setpoint_samples'] == [0, 0, 0, 0], metrics
    q2 = watcher.publishers(2)
    print(f'two answers seen before the next sample: {sorted(watcher.two_drivers())}')
    # The respawned primary stood by until the drive command, then drove again.
    back_t, _ = watcher.first_from('src_tank_2', 2, kill_t_s)
    assert back_t is not None and back_t >= hand_back_t_s, (back_t, hand_back_t_s)
    assert all(p == ['src_tank_2_standby'] for t, p in q2.items() if t_takeover <= t < back_t)
    jump = assert_no_jump(out, t_takeover, 'takeover')
    jump_back = assert_no_jump(out, back_t, 'hand back')
    print(f'stale {metrics["stale_setpoint_samples"]}, conflicting '
          f'{metrics["conflicting_setpoint_samples"]}, jumps {jump:.3g} / {jump_back:.3g} kg/min')
    # The plug after the switches (10 min, sample 60) is handled: the TPM at the plug's
    # capacity at its sample, or at the next one when a message of the plug's sample missed
    # its deadline (under load, or at a hand-back that lands on it: rule 4 of
    # tank_src_controllers.protocol, the held demand or the conditions in force, then the
    # plug told late, one sample behind).
    record = read_record(out / 'timeseries.csv')
    plug_k = 60
    at_capacity = [k for k in (plug_k, plug_k + 1) if record.flows[k][0] <= 3500.0 + 1.0]
    print(f'q0 at the plug: {record.flows[plug_k][0]:.1f}, then '
          f'{record.flows[plug_k + 1][0]:.1f} kg/min (hand-back at t = {back_t:g} s)')
    assert at_capacity, record.flows[plug_k:plug_k + 2]
    assert not metrics['overflow_events'], metrics['overflow_events']


def test_killed_primary_mpc_standby_takes_over_without_falling_back(tmp_path):
    watcher, out, metrics, kill_t_s, killed_at = kill_and_watch(tmp_path, 'mpc', 'mpc', 5)
    t_takeover, samples, wall_ms, answer_ms = takeover_figures(watcher, 'mpc', 0, kill_t_s,
                                                               killed_at)
    assert_took_over_in_time(samples, wall_ms, answer_ms)
    assert metrics['conflicting_setpoint_samples'] == [0, 0, 0, 0], metrics
    # The standby drives: the supervisor never falls back from the MPC.
    assert watcher.codes and all(s == Structure.MPC for s in watcher.codes.values())
    print(f'two answers seen before the next sample: {sorted(watcher.two_drivers())}')
    assert watcher.first_from('mpc', 0, kill_t_s)[0] is None, 'the respawned MPC drove'
    jump = assert_no_jump(out, t_takeover, 'takeover')
    print(f'stale {metrics["stale_setpoint_samples"]}, jump {jump:.3g} kg/min')
