"""Composition as data: which of the line's nodes a container process can hold (pure).

A container (``ros2 run tank_launch line_container``, tank_launch.container_node) runs several
of the line's nodes on one executor in one process. Each keeps its name, its parameters, its
heartbeat and checkpoint, and its ``ros2 node`` / ``ros2 param`` presence; what it gives up is
its own fault domain (docs/deployment.md, "Composition").

Its parameter ``nodes`` lists what it holds, one entry per node:

* ``NAME=PACKAGE/EXECUTABLE``: the node that ``ros2 run PACKAGE EXECUTABLE`` starts, named NAME
  (what a deployment writes);
* ``NAME`` alone, for a node of the line named as the line names it: ``plant``, ``supervisor``,
  ``alarms``, ``src_tank_<i>``, ``mpc``, and the standbys ``..._standby``. A station's ``tank``
  and a standby's ``role`` then follow from the name.

Each node's own parameters are given in the container's arguments as ``-p NAME:param:=value``
(rcl's node-prefixed form) or in a ``--params-file`` with a section per node name, exactly as
ROS applies them to a node of that name.
"""
from __future__ import annotations

from dataclasses import dataclass
import re

from tank_msgs_py import contract, redundancy

#: The package and executable of the container.
CONTAINER_PACKAGE, CONTAINER_EXECUTABLE = 'tank_launch', 'line_container'
#: The container's own ROS node name when none is given (``-r __node:=NAME``).
DEFAULT_CONTAINER = 'line_container'

#: (package, executable) -> 'module:Class' of every node a container can hold. A class takes
#: its node name first (or none) and rclpy's Node keyword arguments (cli_args).
COMPOSABLE = {
    ('tank_plant', 'plant_node'): 'tank_plant.plant_node:PlantNode',
    ('tank_supervisor', 'supervisor_node'): 'tank_supervisor.supervisor_node:SupervisorNode',
    ('tank_alarms', 'alarm_node'): 'tank_alarms.alarm_node:AlarmNode',
    ('tank_src_controllers', 'src_node'): 'tank_src_controllers.src_node:SrcNode',
    ('tank_mpc', 'mpc_node'): 'tank_mpc.mpc_node:MpcNode',
}

_ENTRY = re.compile(r'([A-Za-z][A-Za-z0-9_]*)(?:=([A-Za-z][A-Za-z0-9_]*)/([A-Za-z0-9_.-]+))?$')


class CompositionError(ValueError):
    """An entry of ``nodes`` names nothing a container can hold (the message says why)."""


@dataclass(frozen=True)
class Composed:
    """One node of a container: its name, what starts it, and the parameters its name implies
    (a bare station name's ``tank`` and ``role``)."""

    name: str
    package: str
    executable: str
    implied: tuple = ()

    @property
    def factory(self) -> str:
        """'module:Class' of the node."""
        return COMPOSABLE[(self.package, self.executable)]

    def cli_args(self) -> list[str]:
        """The node's own arguments: its name, and the parameters its name implies."""
        out = ['--ros-args', '-r', f'__node:={self.name}']
        for key, value in self.implied:
            out += ['-p', f'{key}:={value}']
        return out


def _by_line_name(name: str) -> Composed:
    # The line's own naming: a member's primary name and role (tank_msgs_py.redundancy), a
    # station's tank (contract.station_tank).
    primary, role = redundancy.primary_of(name), redundancy.role_of(name)
    tank = contract.station_tank(primary)
    if tank is not None:
        return Composed(name, 'tank_src_controllers', 'src_node',
                        (('tank', tank), ('role', role)))
    if primary == contract.MPC_NODE:
        return Composed(name, 'tank_mpc', 'mpc_node', (('role', role),))
    fixed = {contract.PLANT_NODE: ('tank_plant', 'plant_node'),
             contract.SUPERVISOR_NODE: ('tank_supervisor', 'supervisor_node'),
             contract.ALARMS_NODE: ('tank_alarms', 'alarm_node')}
    if name in fixed:
        return Composed(name, *fixed[name])
    names = ', '.join((*fixed, contract.station_name('<i>'), contract.MPC_NODE,
                       redundancy.member_name('...', redundancy.STANDBY)))
    raise CompositionError(f"'{name}' is no node name of the line ({names}): "
                           'give it as NAME=PACKAGE/EXECUTABLE')


def parse_entry(text: str) -> Composed:
    """One entry of a container's ``nodes`` (module docstring); CompositionError if invalid."""
    match = _ENTRY.match(text.strip()) if isinstance(text, str) else None
    if not match:
        raise CompositionError(f'{text!r} is no entry NAME or NAME=PACKAGE/EXECUTABLE')
    name, package, executable = match.groups()
    if package is None:
        return _by_line_name(name)
    if (package, executable) not in COMPOSABLE:
        raise CompositionError(f"{package}/{executable} cannot run in a container (it can "
                               f"hold: {', '.join(f'{p}/{e}' for p, e in COMPOSABLE)})")
    return Composed(name, package, executable)


def parse_entries(entries) -> list[Composed]:
    """Every entry of ``nodes``; CompositionError for an invalid one or a name given twice."""
    composed = [parse_entry(e) for e in entries]
    names = [c.name for c in composed]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise CompositionError(f"node(s) listed twice: {', '.join(twice)}")
    if not composed:
        raise CompositionError('a container needs at least one node in nodes')
    return composed


def entry(name: str, package: str, executable: str) -> str:
    """The entry a deployment writes for a node: ``NAME=PACKAGE/EXECUTABLE``."""
    return f'{name}={package}/{executable}'


def composable(package: str, executable: str) -> bool:
    return (package, executable) in COMPOSABLE


def container_arguments(container: str, nodes, format_parameters) -> list[str]:
    """The container's ``--ros-args``: its own name, ``nodes``, and each node's parameters in
    the node-prefixed form. ``nodes``: NodeSpec-like rows (name, package, executable,
    parameters); ``format_parameters(dict)`` gives ``['--ros-args', '-p', 'k:=v', ...]``
    (ros2_lite.api.ament.ros_args), so values are written as for a node of its own."""
    out = ['--ros-args', '-r', f'__node:={container}',
           '-p', f"nodes:=[{', '.join(entry(n.name, n.package, n.executable) for n in nodes)}]"]
    for node in nodes:
        words = format_parameters(node.parameters)[1:]
        for flag, rule in zip(words[::2], words[1::2]):
            out += [flag, f'{node.name}:{rule}']
    return out
