"""The line as processes: which nodes a run starts, with which parameters (pure, no rclpy).

:func:`node_specs` is the wiring of one run of ``scripts/run_system.py`` (the plant, the
supervisor, a station per tank, the MPC, their standbys), :func:`line_deployment` the one-host
deployment (tank_launch.deployment) made of it, and :func:`line_run` what a coordinator reads
back from any deployment (a file of ``scripts/run_host.py`` too). The parameter files
(``src/tank_plant/config/<structure>.yaml``) are generated from the same specs
(tank_launch.parameter_files).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

from tank_launch.composition import DEFAULT_CONTAINER
from tank_launch.deployment import (Deployment, DeploymentError, Discovery, Host, NodeSpec)
from tank_launch.respawn import NO_RESPAWN, RespawnPolicy
from tank_msgs_py import contract, redundancy
from tank_msgs_py.contract import Structure
from tank_msgs_py.param_table import LINE_PARAMETERS
from tank_plant.model import LineParams
from tank_plant.scenario import load_scenario, ScenarioError


def node_specs(structure, args, params, scenario_path, dt_s, scenario=None):
    """(name, package, executable, parameters) of every process of one run.

    Every node gets the same line parameters (tank_msgs_py.param_table.LINE_PARAMETERS),
    so each builds the same model of the line (the controllers with the model areas).
    The plant gets the scenario's measurement noise, the supervisor --unmeasured.
    """
    n = args.tanks
    common = dict(params.parameters(), dt_s=dt_s, use_sim_time=True)
    plant = dict(common, mode='realtime' if args.realtime else 'lockstep', speed=args.speed,
                 duration_min=args.duration, autostart=False,
                 lockstep_timeout_s=args.lockstep_timeout)
    if scenario is not None and scenario.noise_m:
        plant.update(noise_m=scenario.noise_m, seed=scenario.seed)
    if getattr(args, 'plant', None):
        # A PLC is the plant (docs/plant_io.md): the plant node is its I/O, in real time.
        plant.update(backend='opcua', endpoint=args.plant, pki_dir=str(args.plant_pki),
                     mode='realtime')
    supervisor = dict(common, structure=structure, scenario=str(scenario_path),
                      with_mpc=structure is Structure.MPC,
                      fallback_on_lost_mpc=bool(args.realtime))
    if getattr(args, 'unmeasured', False):
        supervisor['unmeasured'] = True
    # The real-time deadlines (neighbour_timeout_s, takeover_s, conditions_timeout_s) are
    # not given: every node derives them from the plant's pace (tank_msgs_py.pace), as a
    # node started by hand does.
    station = dict(common, structure=structure if structure.is_src else contract.DEFAULT_FALLBACK)
    specs = [('plant', 'tank_plant', 'plant_node', plant),
             ('supervisor', 'tank_supervisor', 'supervisor_node', supervisor),
             (contract.ALARMS_NODE, 'tank_alarms', 'alarm_node', dict(common))]
    # Without --standby the nodes get exactly the parameters they had before the standbys.
    standby = getattr(args, 'standby', False)
    roles = redundancy.ROLES if standby else (redundancy.PRIMARY,)
    if standby:
        supervisor['with_standbys'] = True

    def member(parameters, role):
        return dict(parameters, role=role) if standby else dict(parameters)
    specs += [(redundancy.member_name(contract.station_name(i), role), 'tank_src_controllers',
               'src_node', member(dict(station, tank=i), role))
              for i in range(1, n + 1) for role in roles]
    if structure is Structure.MPC:
        mpc = dict(common, **dict(args.mpc_param))
        specs += [(redundancy.member_name('mpc', role), 'tank_mpc', 'mpc_node',
                   member(mpc, role)) for role in roles]
    return specs


def line_deployment(structure, args, params, scenario_path, dt_s, domain_id,
                    scenario=None) -> Deployment:
    """The one-host deployment of a run of this script (localhost discovery)."""
    nodes = tuple(NodeSpec(name, package, executable, parameters)
                  for name, package, executable, parameters in
                  node_specs(structure, args, params, scenario_path, dt_s, scenario))
    if getattr(args, 'compose', False):
        nodes = composed(nodes)
    if getattr(args, 'live', None) is not None:
        # The live view: one more node, respawned like the others, outside the line's health.
        nodes += (NodeSpec('foxglove_bridge', 'tank_foxglove', 'foxglove_bridge',
                           dict(params.parameters(), dt_s=dt_s, port=args.live),
                           watched=False),)
    policy = NO_RESPAWN if args.no_respawn else RespawnPolicy(
        restart='on-failure', respawn_delay_s=args.respawn_delay, max_restarts=args.max_restarts)
    return Deployment(hosts=(Host('localhost', nodes, coordinator=True),),
                      discovery=Discovery(domain_id=domain_id), respawn=policy,
                      name=f'run_system_{structure}')


#: The containers of ``run_system.py --compose``: every node but the plant in one, the
#: standbys in another (a container is one fault domain: a standby must not share its
#: primary's).
LINE_CONTAINER, STANDBY_CONTAINER = DEFAULT_CONTAINER, 'standby_container'


def composed(nodes) -> tuple:
    """``nodes`` with every node but the plant in LINE_CONTAINER, standbys in
    STANDBY_CONTAINER (``run_system.py --compose``)."""
    def container(node):
        if node.executable == 'plant_node':
            return None
        if node.parameters.get('role') == redundancy.STANDBY:
            return STANDBY_CONTAINER
        return LINE_CONTAINER
    return tuple(replace(n, container=container(n)) for n in nodes)


@dataclass(frozen=True)
class LineRun:
    """What the coordinator of a deployment runs: read from its plant's and supervisor's
    parameters (the nodes' own defaults where the deployment gives none)."""

    structure: Structure
    scenario: object            # tank_plant.scenario.Scenario
    params: LineParams
    dt_s: float
    duration_min: float
    realtime: bool
    speed: float

    @property
    def steps(self) -> int:
        return int(round(self.duration_min * 60.0 / self.dt_s))


def line_run(deployment: Deployment) -> LineRun:
    """The line run of ``deployment``; DeploymentError if it has no single plant/supervisor."""
    found = {}
    for executable in ('plant_node', 'supervisor_node'):
        nodes = deployment.nodes_by_executable(executable)
        if len(nodes) != 1:
            raise DeploymentError(f'{deployment.name}: the coordinator needs exactly one '
                                  f'{executable} in the deployment, found {len(nodes)}')
        found[executable] = nodes[0].parameters
    plant, supervisor = found['plant_node'], found['supervisor_node']
    line = dict({p.name: p.default for p in LINE_PARAMETERS}, **plant)
    try:
        params = LineParams.from_parameters(line)
        structure = Structure.parse(str(supervisor.get('structure', Structure.SRC_BIAS)))
        scenario = load_scenario(str(supervisor['scenario']), params)
    except KeyError:
        raise DeploymentError(f'{deployment.name}: the supervisor needs a scenario '
                              'parameter') from None
    except (ValueError, ScenarioError) as exc:
        raise DeploymentError(f'{deployment.name}: {exc}') from None
    if plant.get('autostart', True) is not False:
        raise DeploymentError(f'{deployment.name}: the plant needs autostart: false, so that '
                              'it waits for the start gate of the coordinator')
    duration_min = float(plant.get('duration_min', 0.0))
    if not duration_min > 0.0:
        raise DeploymentError(f'{deployment.name}: the plant needs duration_min > 0 for the '
                              'run to end')
    return LineRun(structure, scenario, params, float(line['dt_s']), duration_min,
                   plant.get('mode', 'lockstep') == 'realtime', float(plant.get('speed', 1.0)))
