"""Every package declares what it imports: its package.xml names each ROS package and rosdep
key that its modules import (colcon and rosdep install from it on a full ROS 2 install).

Truth: the imports in the package's own source (ast), against the ``<*depend>`` entries of
its package.xml. PyPI-only imports, which have no rosdep key, are listed here with where
they come from (requirements.txt); a package.xml says so in a comment.
"""
import ast
from pathlib import Path
import sys
import xml.etree.ElementTree as ET

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = sorted(p.parent for p in (ROOT / 'src').glob('*/package.xml'))
#: An imported module and the rosdep key a package.xml names for it.
ROSDEP_KEYS = {'numpy': 'python3-numpy', 'yaml': 'python3-yaml',
               'matplotlib': 'python3-matplotlib', 'cryptography': 'python3-cryptography'}
#: Imports from PyPI alone (requirements.txt): no rosdep key to declare. ros2_lite is a
#: package of this repository that colcon skips (COLCON_IGNORE): on a full ROS install the
#: real ros2cli and rosbag2 take its place.
PYPI_ONLY = {'casadi', 'foxglove', 'rosbags', 'ros2_lite', 'asyncua'}


def imported_top_modules(package_dir):
    modules = set()
    for path in package_dir.rglob('*.py'):
        tree = ast.parse(path.read_text(), str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                modules.update(alias.name.split('.')[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                modules.add(node.module.split('.')[0])
    return modules


def declared(package_dir):
    root = ET.parse(package_dir / 'package.xml').getroot()
    return {e.text.strip() for e in root if e.tag.endswith('depend') and e.text}


@pytest.mark.parametrize('package_dir', PACKAGES, ids=[p.name for p in PACKAGES])
def test_package_xml_declares_every_import(package_dir):
    own = {package_dir.name, 'setup', 'setuptools', 'pytest'}
    needed = {ROSDEP_KEYS.get(m, m) for m in imported_top_modules(package_dir)
              if m not in sys.stdlib_module_names and m not in own and m not in PYPI_ONLY}
    missing = needed - declared(package_dir)
    assert not missing, f'{package_dir.name}/package.xml does not declare {sorted(missing)}'
