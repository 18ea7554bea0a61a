"""Test processes discover ROS peers on localhost only, exactly as the nodes they start do.

Set before any test makes a ROS context (Fast DDS reads its profile at the first participant),
so watchers, injectors and `ros2` verbs in this process join the test's graph on loopback.
"""
from ros2_lite.api.ament import join_localhost_graph

join_localhost_graph()
