"""ament_python packaging of tank_msgs_py: works with pip (venv) and with colcon build."""
from setuptools import find_packages, setup

PACKAGE = 'tank_msgs_py'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        # The ament index marker and package.xml make `ros2 run` and ament_index find us.
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='Tank line team',
    maintainer_email='tank-line@example.com',
    description=('Topic contract of the tank line: names, types, QoS, units, packing'
                 ' and validation.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [

        ],
    },
)
