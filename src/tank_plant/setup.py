"""ament_python packaging of tank_plant: works with pip (venv) and with colcon build."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'tank_plant'
EXECUTABLES = ['plant_node', 'plc_sim']

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        # The ament index marker and package.xml make `ros2 run` and ament_index find us.
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        # Scenarios are data: one YAML file each, found by name (tank_plant.scenario).
        ('share/' + PACKAGE + '/scenarios', sorted(glob('scenarios/*.yaml'))),
        # Parameter files of the whole line, one per structure (--params-file, README).
        ('share/' + PACKAGE + '/config', sorted(glob('config/*.yaml'))),
        # pip ignores setup.cfg's install_scripts, so the `ros2 run` executables
        # (lib/<pkg>/<exe>) are shipped as data files; colcon puts the console
        # scripts at the same place, and both start the same main().
        ('lib/' + PACKAGE, ['bin/' + exe for exe in EXECUTABLES]),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='Tank line team',
    maintainer_email='tank-line@example.com',
    description='Tanks-in-series plant model (pure) and the plant node.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'plant_node = tank_plant.plant_node:main',
            'plc_sim = tank_plant.plc_server:main',
        ],
    },
)
