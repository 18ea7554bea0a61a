"""Packaging of ros2_lite: the `ros2` command for venvs without ros2cli (pip only).

The package carries a COLCON_IGNORE marker: on a full ROS 2 install colcon skips it and the real
ros2cli / rosbag2 provide `ros2`. In the venv, pip installs the `ros2` console script into
`.venv/bin`, which is on PATH once the venv is active.
"""
from setuptools import find_packages, setup

PACKAGE = 'ros2_lite'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE,
         ['package.xml', 'config/fastdds_localhost.xml', 'config/fastdds_udp.xml']),
    ],
    # rosbags is the only dependency that is not a ROS package; it writes and reads bags.
    install_requires=['setuptools', 'pyyaml', 'rosbags'],
    zip_safe=True,
    maintainer='Tank line team',
    maintainer_email='tank-line@example.com',
    description='ros2 run / topic / node / bag verbs with ros2cli syntax on top of rclpy.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'ros2 = ros2_lite.cli:main',
        ],
    },
)
