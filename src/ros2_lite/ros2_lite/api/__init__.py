"""Pure helpers behind the ``ros2`` verbs, also the public API for scripts and system tests
(the launch concerns, deployments, processes and respawn, are the tank_launch package's).

Modules (importing any of them has no side effects):

- :mod:`.ament` -- ament index resolution (``ros2 run``) and the environment of ROS children;
- :mod:`.domain` -- ``unique_domain_id()``: a ROS_DOMAIN_ID per process, locked under /tmp;
- :mod:`.graph` -- deadline loops (``wait_for``, ``wait_for_publishers``, ...);
- :mod:`.interfaces` -- message classes and definitions by type name;
- :mod:`.message` -- YAML values into messages, messages as YAML / CSV;
- :mod:`.qos` -- QoS from command-line keys, QoS that matches publishers;
- :mod:`.rate` -- ``topic hz`` statistics;
- :mod:`.bag` -- rosbag2 bags through rosbags (QoS in metadata, ``bag info`` text).
"""
