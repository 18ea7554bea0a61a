#!/usr/bin/env python3
"""Start the distributed tank-line system, run a scenario, stop it, write the outputs.

    scripts/run_system.py --structure src_bias --compare src_tracking --scenario q3_plug
    scripts/run_system.py --structure src_tracking --scenario q3_plug --realtime --speed 60

Every node runs as its own OS process, resolved the way ``ros2 run`` resolves it (ament
index of the venv, ``lib/<pkg>/<exe>``): the plant, the supervisor, one SRC station per tank
(and the MPC node for ``mpc``). The script waits until every node beats on /diagnostics
and reports that its subscriptions and publishers have matched all their peers, starts the
plant, records levels, flows and conditions from the topics, stops every process with
SIGTERM and writes DIR/timeseries.csv, DIR/metrics.json and DIR/plot.png, as
``simulate.py`` does. Each run uses its own ROS_DOMAIN_ID (unless --domain-id is given) and
localhost-only discovery. Node logs go to DIR/logs/.

The run is a one-host deployment (tank_launch.deployment) built from the arguments and run
by the same code as ``scripts/run_host.py`` runs one host of a deployment file: this script's
process is that host's coordinator (start gate, recording, end of the run, outputs).
"""
import argparse
from pathlib import Path
import sys

from ros2_lite.api.domain import unique_domain_id

from tank_launch.coordinator import RunOptions, run_once
from tank_launch.deployment import DeploymentError, discovery_environment
from tank_launch.hosts import join_graph, RunFailed
from tank_launch.line import line_deployment, line_run
from tank_launch.stop import STOP
from tank_msgs_py.contract import Structure, STRUCTURES
from tank_plant.model import LineParams
from tank_plant.plc_client import CLIENT_NAME, CLIENT_URI
from tank_plant.plc_pki import ensure_own_certificate
from tank_plant.scenario import load_scenario, resolve_scenario, ScenarioError
from tank_sim import disturbance_options
from tank_sim.closed_loop import DEFAULT_DURATION_MIN
from tank_sim.outputs import report_run


def key_value(text):
    name, sep, value = text.partition(':=')
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected NAME:=VALUE, got '{text}'")
    return name, value


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--structure', required=True, choices=STRUCTURES)
    parser.add_argument('--compare', default='', help='comma-separated structures to overlay')
    parser.add_argument('--scenario', required=True, help='scenario name or YAML path')
    parser.add_argument('--tanks', type=int, default=3)
    parser.add_argument('--duration', type=float, default=None, help='simulated minutes')
    parser.add_argument('--dt', type=float, default=10.0, help='sample time [s]')
    parser.add_argument('--realtime', action='store_true', help='pace to the wall clock')
    parser.add_argument('--speed', type=float, default=1.0, help='real-time speed factor')
    parser.add_argument('--out', type=Path, default=Path('out/system'))
    parser.add_argument('--domain-id', type=int, default=None)
    parser.add_argument('--lockstep-timeout', type=float, default=10.0,
                        help='wall seconds the plant waits for a sample\'s answers')
    parser.add_argument('--timeout', type=float, default=None,
                        help='wall seconds for a whole run (default: from the duration)')
    parser.add_argument('--record', type=Path, default=None,
                        help='record every system topic to this rosbag2 directory '
                             '(DIR/<structure> with --compare)')
    parser.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap')
    parser.add_argument('--mpc-param', type=key_value, action='append', default=[],
                        metavar='NAME:=VALUE',
                        help='a parameter of the MPC node, e.g. formulation:=ipopt (repeatable)')
    parser.add_argument('--no-respawn', action='store_true',
                        help='end the run when a node exits (default: restart it)')
    parser.add_argument('--respawn-delay', type=float, default=0.5,
                        help='seconds before the first restart of a node (then doubled)')
    parser.add_argument('--max-restarts', type=int, default=5,
                        help='restarts of one node before the run gives up')
    parser.add_argument('--hold', action='store_true',
                        help='bring the line up, then wait for /tank_line/cmd/start from '
                             'outside before the first sample (attach tools first)')
    parser.add_argument('--live', type=int, default=None, metavar='PORT',
                        help='serve the topics to Foxglove on ws://127.0.0.1:PORT '
                             '(tank_foxglove; 0: any free port, see its log)')
    parser.add_argument('--standby', action='store_true',
                        help='start a hot standby of every station (and of the MPC): '
                             '<name>_standby, role:=standby; it takes over in real time')
    parser.add_argument('--compose', action='store_true',
                        help='run every node but the plant in one container process (the '
                             'standbys in a second): tank_launch.composition')
    parser.add_argument('--plant', default=None, metavar='opc.tcp://HOST:PORT',
                        help='run against a PLC over OPC UA (docs/plant_io.md; real time at '
                        '--speed, the PLC\'s): the plant node is its I/O')
    parser.add_argument('--plant-pki', type=Path, default=None, metavar='DIR',
                        help='with --plant: the plant node\'s certificate in DIR/own/ (made '
                        'on first start; the PLC must trust DIR/own/cert.der); credentials '
                        'from TANK_PLC_USER and TANK_PLC_PASSWORD')
    parser.add_argument('--no-plot', action='store_true')
    disturbance_options.add_arguments(parser)
    args = parser.parse_args(argv)
    args.state_dir = None if args.no_respawn else args.out / 'state'

    structures = [args.structure] + [s for s in args.compare.split(',')
                                     if s and s != args.structure]
    try:
        structures = [Structure.parse(s) for s in structures]
    except ValueError as exc:
        parser.error(str(exc))
    if args.tanks < 1:
        parser.error('--tanks must be at least 1')
    if args.plant:
        if not args.plant.startswith('opc.tcp://'):
            parser.error('--plant needs an endpoint opc.tcp://HOST:PORT')
        if len(structures) > 1:
            parser.error('--plant runs one structure: a PLC is one plant, the runs of '
                         '--compare would follow one another on it')
        args.realtime = True
        args.plant_pki = (args.plant_pki or args.out / 'plc_client_pki').resolve()
        # Made now, so it can be trusted on the PLC before the first attempt.
        cert, _key = ensure_own_certificate(args.plant_pki, CLIENT_URI, CLIENT_NAME)
        print(f'run_system: the plant node\'s certificate is {cert} (the PLC must trust '
              f'it: copy it to its trusted/ folder, docs/plant_io.md)', flush=True)
    params = LineParams(n_tanks=args.tanks)
    try:
        scenario = disturbance_options.apply(args, load_scenario(args.scenario, params))
        scenario_path = resolve_scenario(args.scenario).resolve()
    except ScenarioError as exc:
        print(f'run_system.py: {exc}', file=sys.stderr)
        return 2
    # The controllers' area (model error) reaches every node as a line parameter.
    params = params.with_model_area(scenario.model_area_m2)
    args.duration = args.duration or scenario.duration_min or DEFAULT_DURATION_MIN
    domain = args.domain_id if args.domain_id is not None else unique_domain_id()
    deployments = [line_deployment(s, args, params, scenario_path, args.dt, domain, scenario)
                   for s in structures]
    # This process joins the same isolated graph as its children.
    join_graph(discovery_environment(deployments[0].discovery))
    log_dir = args.out / 'logs'
    log_dir.mkdir(parents=True, exist_ok=True)
    import rclpy
    from rclpy.executors import ExternalShutdownException
    STOP.install()
    rclpy.init()
    print(f'run_system: {", ".join(structures)} on {scenario.name}, {args.tanks} tanks, '
          f'{args.duration:g} min, {"realtime x%g" % args.speed if args.realtime else "lockstep"},'
          f' ROS_DOMAIN_ID={domain}', flush=True)
    try:
        records = []
        for structure, deployment in zip(structures, deployments):
            bag_dir = None if args.record is None else (
                args.record / structure if len(structures) > 1 else args.record)
            opts = RunOptions(out=args.out, record=bag_dir, storage=args.storage,
                              timeout=args.timeout, state_dir=args.state_dir,
                              log_prefix=f'{structure}_', hold=args.hold)
            records.append(run_once(deployment, 'localhost', line_run(deployment), opts,
                                    log_dir))
    except (RunFailed, DeploymentError) as exc:
        if not STOP.requested:
            print(f'run_system.py: {exc}', file=sys.stderr)
            return 1
        records = None      # a node stopped by the same Ctrl-C (its process group) first
    except (KeyboardInterrupt, ExternalShutdownException):
        records = None
    except Exception:
        if not STOP.requested:
            raise
        records = None      # rclpy used by the run after its handler shut the context down
    finally:
        rclpy.try_shutdown()
    if records is None or STOP.requested:
        # Ctrl-C or SIGTERM: the run's finally stopped the nodes.
        print('run_system.py: interrupted, nodes stopped', file=sys.stderr)
        return 130
    report_run(records, scenario.name, args.out, plot=not args.no_plot)
    return 0


if __name__ == '__main__':
    sys.exit(main())
