"""The bag recorder of a run: ``ros2 bag record`` of every system topic, as a line process."""
from __future__ import annotations

from pathlib import Path
import sys

from tank_launch.processes import ManagedProcess
from tank_msgs_py import contract
from tank_msgs_py.contract import Structure
from tank_msgs_py.pace import heartbeat_period_s
from tank_sim.recording import recorded_topics


#: The recorder's process and heartbeat name (processes.json, the line's health).
RECORDER = 'bag_record'


def recorder_process(line, bag_dir, storage, log_path, env):
    """`ros2 bag record` of every system topic, and the topics it must be subscribed to."""
    n_tanks, structure = line.params.n_tanks, line.structure
    topics = recorded_topics(n_tanks)
    ros2 = str(Path(sys.executable).parent / 'ros2')
    # It beats on /diagnostics as every node does, so a hung recorder is seen too.
    period_s = heartbeat_period_s((line.dt_s, line.speed) if line.realtime else None)
    cmd = [ros2, 'bag', 'record', '-o', str(bag_dir), '-s', storage, '--heartbeat', RECORDER,
           '--heartbeat-period', f'{period_s:g}'] + topics
    # Topics with a publisher from the start; command topics get one only when used.
    needed = [contract.CLOCK_TOPIC, contract.LEVELS, contract.TRUE_LEVELS,
              contract.APPLIED_FLOWS, contract.APPLIED_MAXIMA, contract.DISTURBANCES,
              contract.CONDITIONS, contract.EVENTS, contract.STRUCTURE, contract.FLOW_SETPOINTS]
    if structure is Structure.MPC:
        needed += [contract.MPC_DIAGNOSTICS, contract.MPC_STATUS, contract.MPC_ESTIMATE]
    else:
        needed += [contract.tank_topic(i) for i in range(1, n_tanks + 1)]
    return ManagedProcess(RECORDER, cmd, env, log_path), needed
