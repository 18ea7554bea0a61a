"""ros2_lite: the `ros2` command (run, topic, node, param, interface, bag) without ros2cli."""
