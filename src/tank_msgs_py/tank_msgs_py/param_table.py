"""Declarative parameter tables (generate_parameter_library's spirit), pure Python.

Every node's parameters are one table of :class:`Param` rows: name, default, description and
range or choices. :mod:`tank_msgs_py.ros_params` turns a table into ROS parameter
descriptors and validates values on set; here is only the data and the check, so tables and
validation are testable without rclpy.

The line itself is described once, by :data:`LINE_PARAMETERS`: every node's table starts
with it, and every node builds its model from those values
(``tank_plant.model.LineParams.from_parameters``), so a plant, its stations and its MPC
started with the same arguments model the same line.

Changes while a node runs (``ros2 param set``): a row is either ``read_only`` (fixed once the
node runs; a set is refused with :func:`fixed_reason`) or changeable, and then the node gives
:func:`tank_msgs_py.ros_params.declare_parameters` an applier for it that takes the new value
into use at the next sample (e.g. a station's ``tau_c_min`` retunes it bumplessly). Every
row is one or the other: a value accepted but never used would be a silent lie.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any, Optional, Sequence, Tuple

from tank_msgs_py import redundancy
from tank_msgs_py.pace import FROM_PACE

#: ROS parameter type names for array parameters whose default is empty.
DOUBLE_ARRAY = 'double_array'
STRING_ARRAY = 'string_array'


@dataclass(frozen=True)
class Param:
    """One row of a node's parameter table."""

    name: str
    default: Any
    description: str
    #: Inclusive (low, high) for numbers, or for each element of a number array.
    range: Optional[Tuple[float, float]] = None
    #: Allowed values for strings.
    choices: Optional[Tuple[str, ...]] = None
    #: Fixed while the node runs: a change is refused with :func:`fixed_reason`.
    read_only: bool = False
    #: Why a read-only row cannot change while the node runs (empty: the generic reason).
    why_fixed: str = ''
    #: For array parameters whose default is empty: the element type (DOUBLE_ARRAY).
    array_type: Optional[str] = None


def check_value(p: Param, value: Any) -> Optional[str]:
    """Why ``value`` is not acceptable for ``p``, or None if it is (None: not set)."""
    if value is None:
        return None
    if p.choices is not None and value not in p.choices:
        return f"{p.name}: '{value}' is not one of {', '.join(p.choices)}"
    if p.range is not None and not isinstance(value, (str, bool)):
        items = value if isinstance(value, (list, tuple)) or hasattr(value, '__len__') \
            else [value]
        for x in items:
            if not (isinstance(x, (int, float)) and math.isfinite(x)
                    and p.range[0] <= x <= p.range[1]):
                return f'{p.name}: {x} outside [{p.range[0]}, {p.range[1]}]'
    return None


def fixed_reason(p: Param) -> str:
    """The reason a set of read-only ``p`` is refused with, while the node runs."""
    why = p.why_fixed or 'it is used only when the node starts'
    return f'{p.name} is read-only while the node runs ({why}); restart the node to change it'


def find(table: Sequence[Param], name: str) -> Param:
    """The row called ``name`` of ``table`` (KeyError if there is none)."""
    for p in table:
        if p.name == name:
            return p
    raise KeyError(name)


#: Largest line the parameters allow.
MAX_TANKS = 50
#: The report's flow bounds (docs/design.md §1): every flow q_0..q_N in 0..9000 kg/min.
Q_MAX_DEFAULT_KG_MIN = 9000.0

_LINE_FIXED = ('the line is the physical process, modelled alike by every node; a running '
               'line cannot change its tanks')

#: The line: the same values on every node (the start script passes them to all).
LINE_PARAMETERS: Tuple[Param, ...] = (
    Param('n_tanks', 3, 'Number of tanks N in series (the same on every node)',
          (1, MAX_TANKS), read_only=True, why_fixed=_LINE_FIXED),
    Param('dt_s', 10.0, 'Sample time [s] of simulated time (the same on every node)',
          (0.01, 3600.0), read_only=True,
          why_fixed='every node counts samples of it; the line would fall out of step'),
    Param('areas_m2', [], 'Bottom area of each tank [m^2] (empty: pi*4^2 each)', (1e-3, 1e6),
          array_type=DOUBLE_ARRAY, read_only=True, why_fixed=_LINE_FIXED),
    Param('heights_m', [], 'Height of each tank [m] (empty: 8 m each)', (1e-3, 1e3),
          array_type=DOUBLE_ARRAY, read_only=True, why_fixed=_LINE_FIXED),
    Param('q_max_kg_min', Q_MAX_DEFAULT_KG_MIN, 'Upper bound of every flow q_0..q_N [kg/min]',
          (1.0, 1e7), read_only=True, why_fixed=_LINE_FIXED),
    Param('model_areas_m2', [], 'Area of each tank [m^2] the controllers tune and model with '
          '(model error; one value: every tank; empty: the plant\'s areas_m2)', (1e-3, 1e6),
          array_type=DOUBLE_ARRAY, read_only=True,
          why_fixed='the controllers are tuned and their models built with it at start'),
)

LINE_PARAMETER_NAMES = tuple(p.name for p in LINE_PARAMETERS)

#: A node's checkpoint (tank_msgs_py.checkpoint): saved after every sample, continued from
#: at start. The start script gives each node its own file, new for each run.
STATE_FILE = Param('state_file', '', 'Save the state here after every sample and continue from '
                   'it when started again (empty: none)', read_only=True,
                   why_fixed='the checkpoint is read when the node starts')

#: A controller that may run as a redundant pair (stations, the MPC; tank_msgs_py.redundancy).
REDUNDANCY_PARAMETERS: Tuple[Param, ...] = (
    Param('role', redundancy.PRIMARY, 'Member of a redundant pair (standby: computes every '
          'sample silently, drives when the primary\'s answer is missing)',
          choices=redundancy.ROLES, read_only=True,
          why_fixed='a member\'s role is set at start (hand the valves over with cmd/drive)'),
    Param('takeover_s', FROM_PACE, 'Real time: wall seconds after a sample\'s inputs '
          'without the partner\'s answer before a standby drives (0: only on command; -1: '
          '0.6 of a sample from the line\'s pace, 0 in lockstep)', (FROM_PACE, 3600.0),
          read_only=True, why_fixed='a given takeover time is fixed; -1 follows the pace'),
)
