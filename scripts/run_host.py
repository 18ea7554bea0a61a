#!/usr/bin/env python3
"""Start, watch and respawn one host's nodes of a deployment file (deploy/*.yaml).

    scripts/run_host.py deploy/three_hosts.yaml --host stations --out out/stations
    scripts/run_host.py deploy/three_hosts.yaml --host plant --out out/plant   # coordinator

Every host of the file runs this script with its own ``--host``; docs/deployment.md has the
file's schema (tank_launch.deployment) and what to run where. The nodes of the host are
started as ``ros2 run`` resolves them, in one ProcessGroup with the file's respawn policy
(DIR/processes.json, logs in DIR/logs/); the host that runs the discovery server starts it
first. Discovery follows the file (domain, range, static peers or discovery server).

The coordinator host (``coordinator: true``) also does what ``run_system.py`` does for one
host: it waits until every node of the deployment, on any host, beats on /diagnostics and has
matched its peers, starts the plant, records the run (``--record``: a bag of every system
topic), and at the end of the plant's ``duration_min`` stops its own nodes and writes
DIR/timeseries.csv, metrics.json and plot.png. The other hosts run until SIGTERM or Ctrl-C.
Exit status: 0 done, 1 the run failed (a node dead for good, nothing matched in time), 2 a bad
deployment file.
"""
import argparse
from dataclasses import replace
from pathlib import Path
import sys

from rclpy.executors import ExternalShutdownException

from tank_launch.coordinator import RunOptions, run_once
from tank_launch.deployment import DeploymentError, discovery_environment, load_deployment
from tank_launch.hosts import join_graph, RunFailed, serve
from tank_launch.line import line_run
from tank_launch.stop import STOP
from tank_sim.outputs import report_run


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('deployment', type=Path, help='deployment YAML file')
    parser.add_argument('--host', required=True, help="this host's name in the file")
    parser.add_argument('--out', type=Path, default=Path('out/host'))
    parser.add_argument('--domain-id', type=int, default=None,
                        help="ROS_DOMAIN_ID instead of the file's (every host the same)")
    parser.add_argument('--record', type=Path, default=None,
                        help='coordinator: record every system topic to this rosbag2 directory')
    parser.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap')
    parser.add_argument('--timeout', type=float, default=None,
                        help='coordinator: wall seconds for the run (default: from duration)')
    parser.add_argument('--hold', action='store_true',
                        help='coordinator: bring the line up, then wait for '
                             '/tank_line/cmd/start from outside before the first sample')
    parser.add_argument('--no-plot', action='store_true')
    args = parser.parse_args(argv)
    try:
        deployment = load_deployment(args.deployment)
        if args.domain_id is not None:
            if not 0 <= args.domain_id <= 232:
                parser.error('--domain-id must be in 0..232')
            deployment = replace(deployment, discovery=replace(deployment.discovery,
                                                               domain_id=args.domain_id))
        host = deployment.host(args.host)
        line = line_run(deployment) if host.coordinator else None
    except DeploymentError as exc:
        print(f'run_host.py: {exc}', file=sys.stderr)
        return 2
    log_dir = args.out / 'logs'
    log_dir.mkdir(parents=True, exist_ok=True)
    # Checkpoints only when nodes are respawned (as run_system.py without --no-respawn).
    state_dir = args.out / 'state' if deployment.respawn.respawn else None
    env = discovery_environment(deployment.discovery)
    print(f'run_host: {deployment.name}, host {host.name}'
          f'{" (coordinator)" if host.coordinator else ""}: '
          f'{", ".join(n.name for n in host.nodes) or "no nodes"}; ROS_DOMAIN_ID='
          f'{env.get("ROS_DOMAIN_ID", "0")}, discovery '
          f'{deployment.discovery.server_locator or deployment.discovery.range}', flush=True)
    try:
        if not host.coordinator:
            serve(deployment, host.name, args.out, log_dir, state_dir)
            return 0
        # SIGTERM ends the run as Ctrl-C does: this host's nodes are stopped, not orphaned.
        STOP.install()
        join_graph(env)
        import rclpy
        rclpy.init()
        try:
            opts = RunOptions(out=args.out, record=args.record, storage=args.storage,
                              timeout=args.timeout, state_dir=state_dir, hold=args.hold)
            record = run_once(deployment, host.name, line, opts, log_dir)
        finally:
            rclpy.try_shutdown()
    except RunFailed as exc:
        if not STOP.requested:
            print(f'run_host.py: {exc}', file=sys.stderr)
            return 1
        record = None
    except (KeyboardInterrupt, ExternalShutdownException):
        record = None
    except Exception:
        if not STOP.requested:
            raise
        record = None      # as in run_system.py: rclpy used after its handler shut down
    if record is None or STOP.requested:
        print('run_host.py: interrupted, nodes stopped', file=sys.stderr)
        return 130
    print(f'run_host: {line.steps} samples of {line.structure} on {line.scenario.name}',
          flush=True)
    report_run([record], line.scenario.name, args.out, plot=not args.no_plot)
    return 0


if __name__ == '__main__':
    sys.exit(main())
