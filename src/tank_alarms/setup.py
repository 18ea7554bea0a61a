"""ament_python packaging of tank_alarms: works with pip (venv) and with colcon build."""
from setuptools import find_packages, setup

PACKAGE = 'tank_alarms'
EXECUTABLES = ['alarm_node']

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        # The ament index marker and package.xml make `ros2 run` and ament_index find us.
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        # pip ignores setup.cfg's install_scripts, so the `ros2 run` executables
        # (lib/<pkg>/<exe>) are shipped as data files; colcon puts the console
        # scripts at the same place, and both start the same main().
        ('lib/' + PACKAGE, ['bin/' + exe for exe in EXECUTABLES]),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='Tank line team',
    maintainer_email='tank-line@example.com',
    description=('The line\'s alarm system (ISA-18.2): the alarm table, the alarm state '
                 'machine, alarm KPIs and the alarm node.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'alarm_node = tank_alarms.alarm_node:main',
        ],
    },
)
