"""A deployment as data: which node runs on which host, and how the hosts discover each other.

Pure (no rclpy, no processes): :func:`load_deployment` reads and validates a YAML file (or
:func:`parse_deployment` a dict) into a :class:`Deployment`; :meth:`Deployment.host_processes`
turns one host's part into :class:`ProcessSpec` rows (name, argv, environment) that a start
script hands to ``ProcessGroup``; :func:`discovery_environment` gives the environment of every
ROS process of the deployment. ``scripts/run_host.py`` runs one host of a file,
``scripts/run_system.py`` builds a one-host deployment from its arguments and runs it through
the same code.

Schema (keys not listed are errors, so a typo is not silently ignored)::

    name: three_hosts               # optional, for messages
    discovery:                      # optional; default: localhost
      domain_id: 42                 # ROS_DOMAIN_ID 0..232 (optional: the environment's, or
                                    # run_host.py --domain-id)
      range: subnet                 # localhost | subnet | off (ROS_AUTOMATIC_DISCOVERY_RANGE)
      server: {host: plant_host, port: 11811}   # a Fast DDS discovery server instead of
                                    # multicast: started on that host, ROS_DISCOVERY_SERVER
                                    # for every process (range must be subnet)
      # static_peers: [10.77.0.2]   # or, without a server: ROS_STATIC_PEERS (unicast peers
                                    # added to multicast discovery; range subnet only)
    respawn:                        # optional: RespawnPolicy fields for every node
      restart: on-failure           # no | on-failure | always
      respawn_delay_s: 0.5
      max_restarts: 5
    parameters: {n_tanks: 3}        # optional: ROS parameters every node gets
    hosts:
      - name: plant_host            # [A-Za-z0-9_.-]+, unique
        address: 10.77.0.1          # IPv4 (needed for the server host and static peers)
        coordinator: true           # the host that gates the start and ends the run
        nodes:
          - name: plant             # the ROS node name (``-r __node:=NAME``), unique overall
            package: tank_plant
            executable: plant_node
            parameters: {mode: lockstep}    # over the common ones
            ros_args: []            # optional extra ``--ros-args`` words
            watched: true           # false: a tool (e.g. a bridge), respawned like the
                                    # nodes but not in the start gate or the line's health
            container: stations     # optional: run in this host's container process of
                                    # that name with the other nodes naming it (one executor,
                                    # one fault domain: tank_launch.composition)

Exactly one host is the coordinator: the only host, or the one marked ``coordinator: true``
(required when there are several). Parameter values are YAML scalars or lists of scalars.
A container's name is its process's and its own node's: it must differ from every node name;
its nodes must be composable (tank_launch.composition.COMPOSABLE) and take no ``ros_args``.
"""
from dataclasses import dataclass, field, replace
import ipaddress
import math
import os
import re
import sys

import yaml

from ros2_lite.api.ament import (FASTDDS_PROFILES_FILE, package_share_directory, ros_args,
                                 ros_environment)

from tank_launch.composition import (composable, CONTAINER_EXECUTABLE, CONTAINER_PACKAGE,
                                     container_arguments)
from tank_launch.respawn import RespawnPolicy

LOCALHOST, SUBNET, OFF = 'localhost', 'subnet', 'off'
RANGES = (LOCALHOST, SUBNET, OFF)
#: ROS_AUTOMATIC_DISCOVERY_RANGE of each range (localhost goes through ros_environment's
#: profile: the rmw's own LOCALHOST mode finds only 32 processes, see ros2_lite.api.ament).
_RANGE_VALUES = {SUBNET: 'SUBNET', OFF: 'OFF'}
#: Fast DDS's default discovery-server port.
DEFAULT_SERVER_PORT = 11811
#: The Fast DDS profile for discovery across hosts: UDPv4 only, no shared memory (config/).
UDP_PROFILE = 'fastdds_udp.xml'
#: Every variable that decides which graph a process joins; the ones a deployment does not
#: set are removed from a child's environment, so an inherited one cannot redirect it.
DISCOVERY_VARIABLES = ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_STATIC_PEERS',
                       'ROS_DISCOVERY_SERVER', 'ROS_LOCALHOST_ONLY', FASTDDS_PROFILES_FILE)
#: The discovery server executable of the Fast DDS wheel (in the venv's bin/).
SERVER_EXECUTABLE = 'fast-discovery-server'
SERVER_PROCESS = 'discovery_server'

_NAME = re.compile(r'[A-Za-z0-9_.-]+$')
_NODE_NAME = re.compile(r'[A-Za-z][A-Za-z0-9_]*$')


class DeploymentError(ValueError):
    """The deployment file is invalid; the message names the key (``hosts[1].nodes[0].name``)."""


@dataclass(frozen=True)
class Discovery:
    """How the processes of a deployment find each other (see the module docstring)."""

    domain_id: int | None = None
    range: str = LOCALHOST
    static_peers: tuple[str, ...] = ()
    server_host: str | None = None
    server_address: str | None = None
    server_port: int = DEFAULT_SERVER_PORT

    @property
    def server_locator(self) -> str | None:
        """``ADDRESS:PORT`` of the discovery server (ROS_DISCOVERY_SERVER), None without."""
        if self.server_host is None:
            return None
        return f'{self.server_address}:{self.server_port}'


@dataclass(frozen=True)
class NodeSpec:
    """One node of a host: its ROS name, ``ros2 run`` package and executable, parameters."""

    name: str
    package: str
    executable: str
    parameters: dict = field(default_factory=dict)
    ros_args: tuple[str, ...] = ()
    #: Part of the line: the coordinator's start gate waits for it, its health watches it.
    watched: bool = True
    #: The container process it runs in (None: a process of its own).
    container: str | None = None

    def arguments(self) -> list[str]:
        """``--ros-args -p ... -r __node:=NAME ...``: what follows the executable's path."""
        return ros_args(self.parameters) + ['-r', f'__node:={self.name}', *self.ros_args]


@dataclass(frozen=True)
class Host:
    name: str
    nodes: tuple[NodeSpec, ...]
    address: str | None = None
    coordinator: bool = False


@dataclass(frozen=True)
class ProcessSpec:
    """A process to start: its name (its node's or container's), argv and environment, and
    the nodes of the line it holds (a container's several, a node's own one)."""

    name: str
    cmd: list
    env: dict
    nodes: tuple[str, ...] = ()


@dataclass(frozen=True)
class Deployment:
    hosts: tuple[Host, ...]
    discovery: Discovery = Discovery()
    respawn: RespawnPolicy = RespawnPolicy()
    name: str = 'deployment'

    def host(self, name: str) -> Host:
        """The host called ``name``; DeploymentError naming the hosts there are."""
        for host in self.hosts:
            if host.name == name:
                return host
        raise DeploymentError(f"no host '{name}' in {self.name} (hosts: "
                              f"{', '.join(h.name for h in self.hosts)})")

    @property
    def coordinator(self) -> Host:
        return next(h for h in self.hosts if h.coordinator)

    @property
    def nodes(self) -> tuple[NodeSpec, ...]:
        """Every node of every host, in file order."""
        return tuple(node for host in self.hosts for node in host.nodes)

    def node(self, name: str) -> NodeSpec:
        return next(n for n in self.nodes if n.name == name)

    def nodes_by_executable(self, executable: str) -> list[NodeSpec]:
        return [n for n in self.nodes if n.executable == executable]

    def host_processes(self, host_name: str, resolve, base_env=None,
                       server_executable=None) -> list[ProcessSpec]:
        """The processes of host ``host_name``: its discovery server (if it runs one) first.

        ``resolve(package, executable)`` returns the argv prefix of a node (the start scripts
        pass ``command_for(resolve_executable(...))``, as ``ros2 run`` resolves it), so this
        module stays pure. ``server_executable``: the path of fast-discovery-server (default:
        next to this Python, the venv's bin/).
        """
        host = self.host(host_name)
        env = discovery_environment(self.discovery, base_env)
        processes = []
        if self.discovery.server_host == host.name:
            processes.append(ProcessSpec(SERVER_PROCESS, server_command(
                self.discovery, server_executable), server_environment(env)))
        containers = {}
        for node in host.nodes:
            if node.container is None:
                processes.append(ProcessSpec(node.name, list(resolve(
                    node.package, node.executable)) + node.arguments(), env, (node.name,)))
            elif node.container not in containers:
                containers[node.container] = len(processes)
                processes.append(None)      # the container goes where its first node was
        for container, index in containers.items():
            held = [n for n in host.nodes if n.container == container]
            processes[index] = ProcessSpec(
                container, list(resolve(CONTAINER_PACKAGE, CONTAINER_EXECUTABLE))
                + container_arguments(container, held, ros_args), env,
                tuple(n.name for n in held))
        return processes

    def process_of(self, node_name: str) -> str:
        """The name of the process that runs node ``node_name`` (its container's or its own)."""
        node = self.node(node_name)
        return node.container or node.name


def _fail(where: str, message: str):
    raise DeploymentError(f'{where}: {message}')


def _mapping(value, where: str, allowed: set, required: set = frozenset()) -> dict:
    if not isinstance(value, dict):
        _fail(where, f'expected a mapping, got {type(value).__name__}')
    unknown = sorted(set(map(str, value)) - allowed)
    if unknown:
        _fail(where, f"unknown key(s) {', '.join(unknown)} (allowed: "
                     f"{', '.join(sorted(allowed))})")
    missing = sorted(required - set(value))
    if missing:
        _fail(where, f"missing key(s) {', '.join(missing)}")
    return value


def _string(value, where: str, pattern=_NAME) -> str:
    if not isinstance(value, str) or not pattern.match(value):
        _fail(where, f'expected a name matching {pattern.pattern}, got {value!r}')
    return value


def _integer(value, where: str, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        _fail(where, f'expected an integer in {low}..{high}, got {value!r}')
    return value


def _address(value, where: str) -> str:
    try:
        return str(ipaddress.IPv4Address(value))
    except (ipaddress.AddressValueError, ValueError, TypeError):
        _fail(where, f'expected an IPv4 address, got {value!r}')


def _scalar_ok(value) -> bool:
    if isinstance(value, float):
        return math.isfinite(value)
    return isinstance(value, (str, int, bool))


def _parameters(value, where: str) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict):
        _fail(where, f'expected a mapping of parameter: value, got {type(value).__name__}')
    for key, item in value.items():
        if not isinstance(key, str) or not _NODE_NAME.match(key):
            _fail(where, f'parameter name {key!r} is not a ROS parameter name')
        items = item if isinstance(item, list) else [item]
        # ROS parameter arrays hold one type; integers and floats together are doubles.
        kinds = {float if type(x) is int else type(x) for x in items}
        if not all(_scalar_ok(x) for x in items) or len(kinds) > 1:
            _fail(f'{where}.{key}', f'expected a finite scalar or a list of one type, '
                                    f'got {item!r}')
    return dict(value)


def _discovery(value, hosts_by_name: dict) -> Discovery:
    where = 'discovery'
    value = _mapping(value or {}, where, {'domain_id', 'range', 'static_peers', 'server'})
    domain_id = value.get('domain_id')
    if domain_id is not None:
        # 232 is the highest id whose ports stay below 65535 (docs/deployment.md).
        domain_id = _integer(domain_id, f'{where}.domain_id', 0, 232)
    rng = value.get('range', SUBNET if 'server' in value or 'static_peers' in value
                    else LOCALHOST)
    if rng not in RANGES:
        _fail(f'{where}.range', f"expected one of {', '.join(RANGES)}, got {rng!r}")
    peers = value.get('static_peers') or []
    if not isinstance(peers, list):
        _fail(f'{where}.static_peers', 'expected a list of IPv4 addresses')
    peers = tuple(_address(p, f'{where}.static_peers[{i}]') for i, p in enumerate(peers))
    if peers and rng != SUBNET:
        _fail(f'{where}.static_peers', f'needs range subnet (got {rng})')
    server = value.get('server')
    if server is None:
        return Discovery(domain_id, rng, peers)
    server = _mapping(server, f'{where}.server', {'host', 'port'}, {'host'})
    host_name = _string(server['host'], f'{where}.server.host')
    if host_name not in hosts_by_name:
        _fail(f'{where}.server.host', f"no host '{host_name}' in hosts")
    address = hosts_by_name[host_name].address
    if address is None:
        _fail(f'{where}.server.host',
              f"host '{host_name}' runs the discovery server: give it an address")
    if rng != SUBNET or peers:
        _fail(f'{where}.server', 'a discovery server needs range subnet and no static_peers')
    port = _integer(server.get('port', DEFAULT_SERVER_PORT), f'{where}.server.port', 1, 65535)
    return Discovery(domain_id, rng, (), host_name, address, port)


def _respawn(value) -> RespawnPolicy:
    if value is None:
        return RespawnPolicy()
    value = _mapping(value, 'respawn', {'restart', 'respawn_delay_s', 'backoff_factor',
                                        'max_delay_s', 'max_restarts', 'reset_after_s'})
    try:
        return RespawnPolicy(**value)
    except (ValueError, TypeError) as exc:
        _fail('respawn', str(exc))


def _node(value, where: str, common: dict) -> NodeSpec:
    value = _mapping(value, where, {'name', 'package', 'executable', 'parameters', 'ros_args',
                                    'watched', 'container'}, {'name', 'package', 'executable'})
    extra = value.get('ros_args') or []
    if not isinstance(extra, list) or not all(isinstance(a, str) for a in extra):
        _fail(f'{where}.ros_args', 'expected a list of strings')
    watched = value.get('watched', True)
    if not isinstance(watched, bool):
        _fail(f'{where}.watched', f'expected true or false, got {watched!r}')
    spec = NodeSpec(name=_string(value['name'], f'{where}.name', _NODE_NAME),
                    package=_string(value['package'], f'{where}.package', _NODE_NAME),
                    executable=_string(value['executable'], f'{where}.executable'),
                    parameters=dict(common, **_parameters(value.get('parameters'),
                                                          f'{where}.parameters')),
                    ros_args=tuple(extra), watched=watched)
    container = value.get('container')
    if container is None:
        return spec
    container = _string(container, f'{where}.container', _NODE_NAME)
    if not composable(spec.package, spec.executable):
        _fail(f'{where}.container', f'{spec.package}/{spec.executable} cannot run in a '
                                    'container (tank_launch.composition.COMPOSABLE)')
    if extra:
        _fail(f'{where}.ros_args', 'a node in a container takes no ros_args (they would '
                                   'apply to every node of the process)')
    return replace(spec, container=container)


def parse_deployment(data, name: str = 'deployment') -> Deployment:
    """Validate a deployment (the YAML file's content) and return it.

    :raises DeploymentError: naming the offending key and what was expected.
    """
    data = _mapping(data, name, {'name', 'discovery', 'respawn', 'parameters', 'hosts'},
                    {'hosts'})
    name = str(data.get('name', name))
    common = _parameters(data.get('parameters'), 'parameters')
    if not isinstance(data['hosts'], list) or not data['hosts']:
        _fail('hosts', 'expected a non-empty list of hosts')
    hosts, node_names, hosts_of_containers = [], set(), {}
    for i, raw in enumerate(data['hosts']):
        where = f'hosts[{i}]'
        raw = _mapping(raw, where, {'name', 'address', 'coordinator', 'nodes'},
                       {'name', 'nodes'})
        host_name = _string(raw['name'], f'{where}.name')
        if any(h.name == host_name for h in hosts):
            _fail(f'{where}.name', f"host '{host_name}' appears twice")
        if not isinstance(raw['nodes'], list):
            _fail(f'{where}.nodes', 'expected a list of nodes')
        nodes = tuple(_node(n, f'{where}.nodes[{j}]', common) for j, n in
                      enumerate(raw['nodes']))
        for j, node in enumerate(nodes):
            if node.name in node_names:
                _fail(f'{where}.nodes[{j}].name', f"node '{node.name}' appears twice")
            node_names.add(node.name)
        containers = {n.container for n in nodes if n.container is not None}
        hosts_of_containers.update({c: host_name for c in containers})
        coordinator = raw.get('coordinator', False)
        if not isinstance(coordinator, bool):
            _fail(f'{where}.coordinator', f'expected true or false, got {coordinator!r}')
        address = raw.get('address')
        hosts.append(Host(host_name, nodes, None if address is None else
                          _address(address, f'{where}.address'), coordinator))
    for container, host_name in hosts_of_containers.items():
        if container in node_names:
            _fail('hosts', f"container '{container}' (on {host_name}) has a node's name")
    other = [c for c in hosts_of_containers if sum(
        c in {n.container for n in h.nodes} for h in hosts) > 1]
    if other:
        _fail('hosts', f"container(s) {', '.join(sorted(other))} on several hosts: a "
                       'container is one process of one host')
    marked = [h for h in hosts if h.coordinator]
    if len(marked) > 1:
        _fail('hosts', f"several coordinators ({', '.join(h.name for h in marked)}): mark one")
    if not marked:
        if len(hosts) > 1:
            _fail('hosts', 'mark the host that gates the start and ends the run with '
                           'coordinator: true')
        hosts[0] = Host(hosts[0].name, hosts[0].nodes, hosts[0].address, True)
    by_name = {h.name: h for h in hosts}
    return Deployment(tuple(hosts), _discovery(data.get('discovery'), by_name),
                      _respawn(data.get('respawn')), name)


def load_deployment(path) -> Deployment:
    """Read and validate the deployment file at ``path`` (YAML)."""
    path = os.fspath(path)
    try:
        with open(path, encoding='utf-8') as stream:
            data = yaml.safe_load(stream)
    except OSError as exc:
        raise DeploymentError(f'{path}: {exc.strerror}') from None
    except yaml.YAMLError as exc:
        raise DeploymentError(f'{path}: not YAML: {exc}') from None
    try:
        return parse_deployment(data, os.path.splitext(os.path.basename(path))[0])
    except DeploymentError as exc:
        raise DeploymentError(f'{path}: {exc}') from None


def udp_profile() -> str:
    """The installed UDP-only Fast DDS profile for discovery across hosts (see the file)."""
    path = os.path.join(package_share_directory('ros2_lite'), UDP_PROFILE)
    if not os.path.isfile(path):
        raise LookupError(f'{path} is missing: run scripts/bootstrap.sh')
    return path


def discovery_environment(discovery: Discovery, base=None) -> dict:
    """The environment of a ROS process of the deployment (a copy of ``base`` or os.environ).

    * localhost: :func:`ros2_lite.api.ament.ros_environment` (loopback profile, 120 processes);
    * subnet: ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` (multicast on every interface) with the
      UDP-only profile, and ``ROS_STATIC_PEERS`` (``;``-separated) when given;
    * server: as subnet, plus ``ROS_DISCOVERY_SERVER=ADDRESS:PORT``: Fast DDS then makes every
      participant a client of that server and sends no multicast;
    * off: ``ROS_AUTOMATIC_DISCOVERY_RANGE=OFF`` (no discovery: a process sees only itself).

    ``ROS_DOMAIN_ID`` is the deployment's when it names one, else kept from ``base``.
    Every other discovery variable of ``base`` is removed.
    """
    env = dict(os.environ if base is None else base)
    for key in DISCOVERY_VARIABLES:
        if key != 'ROS_DOMAIN_ID':
            env.pop(key, None)
    env = ros_environment(discovery.domain_id, localhost_only=discovery.range == LOCALHOST,
                          base=env)
    if discovery.range == LOCALHOST:
        return env
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = _RANGE_VALUES[discovery.range]
    # UDP only: a shared-memory transport would bypass the network between two "hosts" on
    # one machine (network namespaces share /dev/shm), so a cut link would not cut them; and
    # a SIGKILLed node can leave a shared-memory port locked (see fastdds_localhost.xml).
    env[FASTDDS_PROFILES_FILE] = udp_profile()
    if discovery.static_peers:
        env['ROS_STATIC_PEERS'] = ';'.join(discovery.static_peers)
    if discovery.server_locator:
        env['ROS_DISCOVERY_SERVER'] = discovery.server_locator
    return env


def server_command(discovery: Discovery, executable=None) -> list[str]:
    """argv of the Fast DDS discovery server (server id 0, listening on its host's address)."""
    executable = executable or os.path.join(os.path.dirname(sys.executable), SERVER_EXECUTABLE)
    return [executable, '-i', '0', '-l', discovery.server_address,
            '-p', str(discovery.server_port)]


def server_environment(env: dict) -> dict:
    """``env`` for fast-discovery-server: the venv's lib/ first on LD_LIBRARY_PATH.

    It is a plain C++ executable: nothing re-execs it with the wheels' library path as the
    Python bootstrapper does for Python processes, so it needs libfastrtps found explicitly.
    It is no ROS participant of the domain, so it gets no discovery variables.
    """
    env = {k: v for k, v in env.items() if k not in DISCOVERY_VARIABLES}
    lib = os.path.join(sys.prefix, 'lib')
    env['LD_LIBRARY_PATH'] = os.pathsep.join(p for p in (lib, env.get('LD_LIBRARY_PATH'))
                                             if p)
    return env
