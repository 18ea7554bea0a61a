"""One host's processes: started, watched, respawned and stopped (tank_launch.processes).

:func:`start_host` starts the nodes a deployment puts on a host, as ``ros2 run`` resolves
them; :func:`serve` runs a host that does not coordinate until SIGTERM or Ctrl-C;
:func:`join_graph` makes the calling process join its children's graph.
"""
from __future__ import annotations

from dataclasses import replace
import os
from pathlib import Path
import shutil
import signal
import time

from ros2_lite.api.ament import AMENT_PREFIX_PATH, command_for, resolve_executable

from tank_launch.deployment import Deployment, DISCOVERY_VARIABLES
from tank_launch.processes import DEAD, ManagedProcess, ProcessGroup

#: Wall seconds per node for the whole line to stop on SIGTERM before it is killed.
STOP_S_PER_NODE = 0.25


class RunFailed(RuntimeError):
    """The system did not run to the end (the message says which node and why)."""


def join_graph(env: dict) -> None:
    """Make this process join the graph of its children (before its first ROS context)."""
    for key in DISCOVERY_VARIABLES + (AMENT_PREFIX_PATH,):
        if key in env:
            os.environ[key] = env[key]
        else:
            os.environ.pop(key, None)


def start_host(deployment: Deployment, host_name: str, out: Path, log_dir: Path,
               log_prefix: str = '', state_dir: Path | None = None) -> ProcessGroup:
    """Start the processes of one host of ``deployment`` in a ProcessGroup (respawned by the
    deployment's policy, DIR/processes.json). With ``state_dir`` each node saves its
    checkpoint there (``state_file``) and continues from it when it is respawned; the
    directory is emptied first, as checkpoints of another run must not be continued from.
    """
    if state_dir is not None:
        shutil.rmtree(state_dir, ignore_errors=True)
        state_dir.mkdir(parents=True)
        host = deployment.host(host_name)
        # The line's nodes; tools (watched: false) keep no state of the line.
        nodes = tuple(replace(n, parameters=dict(
            {'state_file': str(state_dir / f'{n.name}.json')}, **n.parameters))
            if n.watched else n for n in host.nodes)
        deployment = replace(deployment, hosts=tuple(
            replace(h, nodes=nodes) if h.name == host_name else h for h in deployment.hosts))
    group = ProcessGroup(status_path=out / 'processes.json', policy=deployment.respawn)
    for spec in deployment.host_processes(
            host_name, lambda package, exe: command_for(resolve_executable(package, exe))):
        group.add(ManagedProcess(spec.name, spec.cmd, spec.env,
                                 log_dir / f'{log_prefix}{spec.name}.log'))
    group.start()
    return group


def poll_group(group: ProcessGroup, label: str) -> list:
    """The group's new events, printed; RunFailed when a process is dead for good."""
    events = group.poll()
    for event in events:
        print(f'  {label}: {event}', flush=True)
        if event.kind == DEAD:
            tail = '\n'.join(group[event.name].output().splitlines()[-5:])
            raise RunFailed(f'{event.name} exited with status {event.exit_code} '
                            f'({event.reason}):\n{tail}')
    return events


def serve(deployment: Deployment, host_name: str, out: Path, log_dir: Path,
          state_dir: Path | None = None) -> None:
    """Start, watch and respawn a host's processes until SIGTERM or SIGINT (not a coordinator:
    the coordinator's host gates the start and ends the run)."""
    stop = []
    previous = {sig: signal.signal(sig, lambda *_: stop.append(True))
                for sig in (signal.SIGTERM, signal.SIGINT)}
    group = None
    try:
        group = start_host(deployment, host_name, out, log_dir, state_dir=state_dir)
        print(f'  {host_name}: started {", ".join(p.name for p in group)}', flush=True)
        while not stop:
            poll_group(group, host_name)
            time.sleep(0.05)
    finally:
        if group is not None:
            group.stop_all(timeout_s=max(group.stop_timeout_s, STOP_S_PER_NODE * len(group)))
        for sig, handler in previous.items():
            signal.signal(sig, handler)
