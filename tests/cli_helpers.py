"""The ros2 command as the CLI tests run it: the venv's executable, this process's domain."""
import os
import subprocess
import sys

from ros2_lite.api.ament import ros_environment
from ros2_lite.api.domain import unique_domain_id

ROS2 = os.path.join(os.path.dirname(sys.executable), 'ros2')


def cli_environment() -> dict:
    """Environment of every child: this process's own domain, localhost only."""
    assert os.path.exists(ROS2), 'run scripts/bootstrap.sh to install the ros2 command'
    return ros_environment(domain_id=unique_domain_id(), localhost_only=True)


def ros2(env, *args, timeout=60.0) -> subprocess.CompletedProcess:
    """Run ``ros2 args...`` to completion and return its result (text output)."""
    return subprocess.run([ROS2, *args], env=env, capture_output=True, text=True,
                          timeout=timeout)
