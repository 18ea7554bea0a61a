"""Helpers for the system tests: run the scripts, start nodes, compare records.

Each test process has its own ROS_DOMAIN_ID (ros2_lite.api.domain) and localhost-only
discovery; every process started here is stopped in a finally (tank_launch.processes: by
its process group, never by a remembered PID).
"""
from pathlib import Path
import subprocess
import sys

import numpy as np
from ros2_lite.api.ament import command_for, resolve_executable, ros_args, ros_environment
from ros2_lite.api.domain import unique_domain_id
from tank_launch.processes import ManagedProcess

from tank_sim.record import RunRecord

ROOT = Path(__file__).resolve().parent.parent
SCRIPTS = ROOT / 'scripts'
#: run_system.py's wall-clock limits for a long lockstep line (20 to 50 tanks), for tests that
#: check its result, not its liveness: the plant's wait for one sample's answers (default
#: 10 s) and the whole run's (default 60 s + 20 s per simulated minute). scripts/test.sh runs
#: these tests beside the real-time runs at the lowest CPU priority, where a 50-tank
#: container once went past both (one sample over 10 s, 24 of 30 samples in 160 s), and a
#: later clean-clone run took 398 s for it (5 simulated min). 900 s stays inside
#: pytest.ini's 1200 s backstop with test_system_hosts' 240 s for start-up on top.
PATIENT_LOCKSTEP_SAMPLE_S = 60.0
PATIENT_LOCKSTEP_RUN_S = 900.0
PATIENT_LOCKSTEP = ('--lockstep-timeout', PATIENT_LOCKSTEP_SAMPLE_S,
                    '--timeout', PATIENT_LOCKSTEP_RUN_S)
#: A caller's wait for such a run [wall s]: the run, and 240 s for its nodes to come up.
PATIENT_LOCKSTEP_WAIT_S = PATIENT_LOCKSTEP_RUN_S + 240.0


def env():
    return ros_environment(unique_domain_id())


def run_script(name, *args, timeout_s=600, check=True):
    """Run scripts/<name> with this interpreter in the test's domain; return the result."""
    result = subprocess.run([sys.executable, str(SCRIPTS / name), *map(str, args)],
                            env=env(), capture_output=True, text=True, timeout=timeout_s)
    if check and result.returncode != 0:
        raise AssertionError(f'{name} {args} failed ({result.returncode}):\n'
                             f'{result.stdout}\n{result.stderr}')
    return result


def start_system(tmp_path, structure, duration_min, *extra, speed=60.0, environ=None):
    """run_system.py in real time on q3_plug, console to tmp_path/console.txt: (process,
    output directory, console file). ``environ``: variables added to the test's."""
    out = tmp_path / 'run'
    console = open(tmp_path / 'console.txt', 'w')
    proc = subprocess.Popen(
        [sys.executable, str(SCRIPTS / 'run_system.py'), '--structure', structure,
         '--scenario', 'q3_plug', '--duration', str(duration_min), '--realtime', '--speed',
         str(speed), '--out', str(out), '--no-plot', '--domain-id', str(unique_domain_id()),
         *extra], env={**env(), **(environ or {})}, stdout=console, stderr=subprocess.STDOUT)
    return proc, out, console


def signal_node(out, name, sig, timeout_s=60.0):
    """Send ``sig`` to node ``name`` of the run in ``out`` (by a pidfd checked against its
    start time, never a remembered PID); return the PID it had."""
    import signal

    from tank_launch.children import open_child
    with open_child(out / 'processes.json', name, timeout_s) as node:
        assert node.send_signal(sig), f'{name} had exited before {signal.Signals(sig).name}'
        return node.pid


def finish(proc, console, tmp_path, timeout_s):
    """Wait for a :func:`start_system` run (SIGTERM past the timeout): (exit code, console)."""
    import signal

    try:
        code = proc.wait(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=30)
        console.close()
    return code, (tmp_path / 'console.txt').read_text()


def node_process(name, package, executable, parameters, log_dir, extra=()):
    """A ManagedProcess for `ros2 run package executable --ros-args -p ...`."""
    cmd = command_for(resolve_executable(package, executable)) + ros_args(parameters)
    cmd += list(extra)
    return ManagedProcess(name, cmd, env(), Path(log_dir) / f'{name}.log')


def read_record(path):
    return RunRecord.read_csv(Path(path))


def assert_records_equal(a, b, atol=1e-9, what=''):
    assert len(a) == len(b), f'{what}: {len(a)} rows vs {len(b)}'
    for name in ('t_min', 'levels', 'flows', 'flow_maxima', 'tpm_setpoint', 'level_setpoints'):
        np.testing.assert_allclose(np.array(getattr(a, name)), np.array(getattr(b, name)),
                                   rtol=0, atol=atol, err_msg=f'{what}: column {name}')


class LevelsWatcher:
    """A node in this test process's domain that follows the plant's sample stamps."""

    def __init__(self, topics=()):
        """Follow the levels and keep every sample's data (``levels[t_s]``), and keep the
        data of every message on each of ``topics`` (``received[topic]``, in arrival order: a
        list of floats, or the text of a String topic).
        """
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from std_msgs.msg import Float64MultiArray, String

        from tank_msgs_py import contract
        from tank_msgs_py.ros_qos import topic_qos

        self._rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context, domain_id=unique_domain_id())
        self.node = rclpy.create_node('levels_watcher', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.stamps = []
        self.levels = {}
        self.received = {topic: [] for topic in topics}

        def on_levels(msg):
            # [t_s, h1..hN, quality1..qualityN]: the readings.
            n = (len(msg.data) - 1) // 2
            self.stamps.append(msg.data[0])
            self.levels[msg.data[0]] = list(msg.data[1:n + 1])
        self.node.create_subscription(Float64MultiArray, contract.LEVELS, on_levels,
                                      topic_qos(contract.LEVELS))
        for topic in topics:
            text = contract.find_topic(topic).type == contract.STRING
            self.node.create_subscription(
                String if text else Float64MultiArray, topic,
                lambda msg, topic=topic, text=text: self.received[topic].append(
                    msg.data if text else list(msg.data)),
                topic_qos(topic))

    def wait_until(self, t_s, timeout_s, proc=None):
        """Spin until a levels sample at or after ``t_s`` arrived (False on timeout/exit)."""
        import time
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and (proc is None or proc.poll() is None):
            if self.stamps and max(self.stamps) >= t_s:
                return True
            self.executor.spin_once(timeout_sec=0.02)
        return bool(self.stamps) and max(self.stamps) >= t_s

    def spin_until(self, predicate, timeout_s):
        """Spin until ``predicate()`` holds (False on timeout)."""
        import time
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() >= deadline:
                return False
            self.executor.spin_once(timeout_sec=0.02)
        return True

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


def drivers_in_time(setpoints, levels_at, dt_s):
    """Who drove each flow at each sample: {(k, j): {publisher}}, and the late answers.

    ``setpoints``: (t_s, first_flow_index, n_flows, publisher, received_at) of every
    flow_setpoints message seen; ``levels_at``: {t_s: received_at} of the levels. An answer
    to sample k received after the levels of sample k+1 came too late to drive anything (the
    plant had stepped; it drops answers to past samples): it is counted in ``late``
    ({(k, j): {publisher}}), not as a driver.
    """
    drivers, late = {}, {}
    for t_s, first, count, publisher, at in setpoints:
        k = int(round(t_s / dt_s))
        following = levels_at.get((k + 1) * dt_s)
        target = late if following is not None and at > following else drivers
        for j in range(first, first + count):
            target.setdefault((k, j), set()).add(publisher)
    return drivers, late
