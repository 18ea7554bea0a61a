"""The line's ``--params-file`` YAML files, generated from the node specs (tank_launch.line).

``src/tank_plant/config/<structure>.yaml`` gives a line started by hand (``ros2 run <pkg>
<exe> --ros-args --params-file FILE``, README) what ``scripts/run_system.py --realtime
--speed 60`` gives its nodes: the values come from :func:`tank_launch.line.node_specs`, or
from the node's parameter table where the specs set none. A file shows the line's keys and,
per node, the keys of :data:`SHOWN`; the rest are the tables' defaults. Comments cite the
report. The files are generated and a test keeps them equal to :func:`render`:

    python -m tank_launch.parameter_files --write src/tank_plant/config
    python -m tank_launch.parameter_files --check src/tank_plant/config
"""
from __future__ import annotations

import argparse
from pathlib import Path
import sys
from typing import Dict, List, Optional, Sequence, Tuple

from tank_launch.line import node_specs
from tank_msgs_py.contract import Structure
from tank_plant.model import LineParams

#: What each structure is in the report (the file's first line).
STRUCTURE_NOTES = {
    Structure.PI_OUTLET: 'figure 7: one PI per tank on its outlet, the TPM fixed at the inlet',
    Structure.SRC: 'figure 9: split-range control with min selectors',
    Structure.SRC_BIAS: 'section 3.4: split-range control with the bias update',
    Structure.SRC_TRACKING: 'beyond the report (ch. 6): the internal signal tracks the '
                            'applied flows',
    Structure.MPC: 'section 3.5: one MPC for the line (Q = 1000 I, W = 1e-4 I, R = 1e-2 I, '
                   'N = 360)',
}
#: (key, comment) of the line's parameters every node gets (the ``/**`` section).
COMMON: Tuple[Tuple[str, Optional[str]], ...] = (
    ('n_tanks', "the report's three tanks"),
    ('dt_s', "10 s samples (the MPC's sampling time)"),
    ('q_max_kg_min', 'every flow 0..9000 kg/min'),
)
COMMON_NOTE = '# areas_m2 / heights_m unset: pi*4^2 m^2 and 8 m per tank (8 m diameter)'
#: Per executable, (key, comment) shown in its section.
SHOWN: Dict[str, Tuple[Tuple[str, Optional[str]], ...]] = {
    'plant_node': (('mode', None), ('speed', None)),
    'supervisor_node': (('structure', None), ('fallback_structure', None), ('with_mpc', None),
                        ('tpm_setpoint_kg_min', 'q* = 4500 kg/min at the inlet')),
    'src_node': (('tank', None), ('structure', None),
                 ('tau_c_min', 'SIMC tau_c = 3 min, theta = 0 (appendix B)')),
    'mpc_node': (('formulation', None), ('horizon_steps', '60 min'), ('level_weight', None),
                 ('flow_weight', None), ('move_weight', None)),
    # The alarm node takes the line's keys only (the /** section).
    'alarm_node': (),
}
#: The speed of the files' real-time line (x60: a 10 s sample every 1/6 s).
SPEED = 60.0


def node_tables() -> Dict[str, Sequence]:
    """{executable: its parameter table} (imports the node modules, hence rclpy)."""
    from tank_mpc.mpc_node import PARAMETERS as MPC
    from tank_plant.plant_node import PARAMETERS as PLANT
    from tank_src_controllers.src_node import PARAMETERS as STATION
    from tank_alarms.alarm_node import PARAMETERS as ALARMS
    from tank_supervisor.supervisor_node import PARAMETERS as SUPERVISOR
    return {'plant_node': PLANT, 'supervisor_node': SUPERVISOR, 'src_node': STATION,
            'mpc_node': MPC, 'alarm_node': ALARMS}


def specs(structure: Structure) -> List[Tuple[str, str, str, dict]]:
    """The node specs of the files' line: 3 tanks, real time x60, the report's settings."""
    args = argparse.Namespace(tanks=3, realtime=True, speed=SPEED, duration=60.0,
                              lockstep_timeout=10.0, mpc_param=[])
    return node_specs(Structure(structure), args, LineParams(n_tanks=3), 'q3_plug', 10.0)


def _yaml(value) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    return str(value)


def _section(indent: str, rows: Sequence[Tuple[str, object, Optional[str]]]) -> List[str]:
    """``key: value`` lines, the comments aligned two columns after the longest commented."""
    texts = [f'{key}: {_yaml(value)}' for key, value, _c in rows]
    width = max((len(t) for t, (_k, _v, c) in zip(texts, rows) if c), default=0) + 2
    return [indent + (t.ljust(width) + f'# {c}' if c else t)
            for t, (_k, _v, c) in zip(texts, rows)]


def render(structure: Structure, tables: Optional[Dict[str, Sequence]] = None) -> str:
    """The parameter file of ``structure``."""
    structure = Structure(structure)
    tables = tables or node_tables()
    rows = specs(structure)
    lines = [f"# The report's settings for `{structure}` ({STRUCTURE_NOTES[structure]}).",
             '# Generated from the node specs (tank_launch.parameter_files): do not edit.',
             '# Every node of the line: ros2 run <pkg> <exe> --ros-args --params-file '
             'THIS_FILE',
             '# (stations: add -p tank:=<i> or -r __node:=src_tank_<i>; see the README).',
             '/**:', '  ros__parameters:']
    plant = rows[0][3]
    lines += _section('    ', [(k, plant[k], c) for k, c in COMMON]) + ['    ' + COMMON_NOTE]
    for name, _package, executable, parameters in rows:
        defaults = {row.name: row.default for row in tables[executable]}
        shown = [(k, parameters.get(k, defaults[k]), c) for k, c in SHOWN[executable]]
        if shown:
            lines += [f'{name}:', '  ros__parameters:'] + _section('    ', shown)
    return '\n'.join(lines) + '\n'


def file_name(structure: Structure) -> str:
    return f'{Structure(structure)}.yaml'


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    action = parser.add_mutually_exclusive_group(required=True)
    action.add_argument('--write', type=Path, metavar='DIR', help='write every file into DIR')
    action.add_argument('--check', type=Path, metavar='DIR',
                        help='exit 1 if a file in DIR differs from what the specs give')
    args = parser.parse_args(argv)
    tables = node_tables()
    stale = []
    for structure in Structure:
        text = render(structure, tables)
        path = (args.write or args.check) / file_name(structure)
        if args.write:
            path.write_text(text)
        elif not path.is_file() or path.read_text() != text:
            stale.append(str(path))
    if stale:
        print('stale (regenerate with --write): ' + ', '.join(stale), file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
