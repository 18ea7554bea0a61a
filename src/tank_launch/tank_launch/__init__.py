"""The launch layer of the tank line (ROS ``launch`` is not available): what runs where, and
the processes that run it. No module imports rclpy at import time.

- :mod:`.line` -- the nodes of a run and their parameters (node specs), the one-host
  deployment of ``scripts/run_system.py``, what a coordinator reads from a deployment;
- :mod:`.parameter_files` -- the ``--params-file`` YAML files, generated from the node specs;
- :mod:`.deployment` -- a deployment file as data (hosts, nodes, discovery, respawn);
- :mod:`.processes` -- child processes stopped cleanly and respawned, with a status file;
- :mod:`.children` -- a child of another process, opened by pidfd from that status file;
- :mod:`.respawn` -- the respawn policy (ROS 2 launch's and systemd's vocabulary);
- :mod:`.hosts` -- one host's processes: start, watch, serve;
- :mod:`.recorder` -- the run's ``ros2 bag record`` process;
- :mod:`.coordinator` -- the start gate, the recording and the end of a run;
- :mod:`.stop` -- SIGTERM and Ctrl-C noted, acted on at the run's next look.

``scripts/run_system.py`` and ``scripts/run_host.py`` are the command lines over it.
"""
