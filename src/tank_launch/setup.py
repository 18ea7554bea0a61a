"""ament_python packaging of tank_launch: works with pip (venv) and with colcon build."""
from setuptools import find_packages, setup

PACKAGE = 'tank_launch'
EXECUTABLES = ['line_container']

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        # The ament index marker and package.xml make ament_index find us.
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        # pip ignores setup.cfg's install_scripts, so the `ros2 run` executables
        # (lib/<pkg>/<exe>) are shipped as data files; colcon puts the console
        # scripts at the same place, and both start the same main().
        ('lib/' + PACKAGE, ['bin/' + exe for exe in EXECUTABLES]),
    ],
    install_requires=['setuptools', 'pyyaml'],
    zip_safe=True,
    maintainer='Tank line team',
    maintainer_email='tank-line@example.com',
    description=('The launch layer of the tank line: node specs, deployments, processes, '
                 'respawn, the bag recorder and the run coordinator.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'line_container = tank_launch.container_node:main',
        ],
    },
)
