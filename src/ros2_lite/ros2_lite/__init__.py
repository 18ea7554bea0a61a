"""ros2_lite: the `ros2` command (run, topic, node, bag) for venvs without ros2cli."""
