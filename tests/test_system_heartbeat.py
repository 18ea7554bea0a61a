"""The heartbeat beats from its own thread while the node's executor runs, and only then.

In one process, on this test's own domain: a node with a Heartbeat and a listener on
/diagnostics, each in its own executor. While both executors spin, beats arrive. When the
beating node's executor stops (as when a callback never returns), the thread beats on for a
while (it does not need the executor for each beat) and then stops (the executor no longer
proves that it runs); when the executor spins again, the beats come back. Waits are deadline
loops; what is checked is which beats arrive, not how fast.

The period follows the line's pace: before any pace the node beats at the unpaced period;
a pace published latched on contract.PACE (as the plant does) sets the period the beats
announce.
"""
import time

from diagnostic_msgs.msg import DiagnosticArray
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from ros2_lite.api.domain import unique_domain_id
from ros2_lite.api.graph import wait_for
from std_msgs.msg import Float64MultiArray

from tank_msgs_py import codec, contract
from tank_msgs_py.pace import heartbeat_period_s, heartbeat_timeout_s
from tank_msgs_py.ros_diagnostics import EXECUTOR_STALL_S, Heartbeat
from tank_msgs_py.ros_messages import array_msg
from tank_msgs_py.ros_qos import topic_qos

DEADLINE_S = 20.0


def test_beats_follow_the_executor_not_each_executor_wake():
    context = Context()
    rclpy.init(context=context, domain_id=unique_domain_id())
    beating = listener = heartbeat = None
    try:
        beating = rclpy.create_node('beating', context=context)
        heartbeat = Heartbeat(beating, lambda: (contract.OK, 'ok', {}))
        listener = rclpy.create_node('listener', context=context)
        beats = []
        listener.create_subscription(
            DiagnosticArray, contract.DIAGNOSTICS,
            lambda msg: beats.extend(
                (time.monotonic(), {kv.key: kv.value for kv in s.values})
                for s in msg.status if s.name == 'beating'),
            topic_qos(contract.DIAGNOSTICS))
        beating_executor = SingleThreadedExecutor(context=context)
        beating_executor.add_node(beating)
        listening_executor = SingleThreadedExecutor(context=context)
        listening_executor.add_node(listener)

        def spin(both: bool):
            if both:
                beating_executor.spin_once(timeout_sec=0.0)
            listening_executor.spin_once(timeout_sec=0.01)

        def beats_since(t):
            return [b for b in beats if b[0] >= t]

        assert wait_for(lambda: spin(True) or len(beats) >= 2, DEADLINE_S, poll_s=0.0), \
            'no beats while both executors spin'
        assert float(beats[0][1][contract.HEARTBEAT_PERIOD_KEY]) == \
            contract.HEARTBEAT_UNPACED_S, 'no pace yet: the unpaced period'

        # The plant's pace at x60 (10 s samples): the beats speed up and say so.
        pace = listener.create_publisher(Float64MultiArray, contract.PACE,
                                         topic_qos(contract.PACE))
        pace.publish(array_msg(codec.pack_pace(10.0, 60.0), contract.PACE_FIELDS))
        expected = heartbeat_period_s((10.0, 60.0))

        def paced():
            spin(True)
            return beats and float(beats[-1][1][contract.HEARTBEAT_PERIOD_KEY]) == expected

        assert wait_for(paced, DEADLINE_S, poll_s=0.0), 'the beats did not follow the pace'
        assert heartbeat.period_s == expected
        assert wait_for(lambda: spin(True) or len(beats) >= 8, DEADLINE_S, poll_s=0.0)

        paused = time.monotonic()

        def silent():
            spin(False)
            last = beats[-1][0] if beats else paused
            # No beat for four times its STALE timeout: silent.
            return time.monotonic() - last >= 4 * heartbeat_timeout_s(
                heartbeat.period_s)

        assert wait_for(silent, DEADLINE_S, poll_s=0.0), \
            'the heartbeat went on with the executor stopped'
        after_pause = beats_since(paused + 0.25 * EXECUTOR_STALL_S)
        assert after_pause, 'the thread stopped with the executor: it beat from the executor'

        resumed = time.monotonic()
        assert wait_for(lambda: spin(True) or len(beats_since(resumed)) >= 3, DEADLINE_S,
                        poll_s=0.0), 'the beats did not come back with the executor'
    finally:
        if heartbeat is not None:       # its thread first: it publishes on ``beating``
            heartbeat.stop()
        for node in (beating, listener):
            if node is not None:
                node.destroy_node()
        rclpy.try_shutdown(context=context)
