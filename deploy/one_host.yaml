# The whole line on one host: what scripts/run_system.py runs for
#   --structure src_tracking --scenario q3_plug --duration 60
# Run:  scripts/run_host.py deploy/one_host.yaml --host local --out out/one_host
# Schema: docs/deployment.md (tank_launch.deployment).
name: one_host
discovery:
  range: localhost          # loopback only (the 120-process profile); domain from the env
respawn: {restart: on-failure, respawn_delay_s: 0.5, max_restarts: 5}
parameters:                 # every node models the same line
  n_tanks: 3
  dt_s: 10.0
  use_sim_time: true
hosts:
  - name: local
    nodes:
      - name: plant
        package: tank_plant
        executable: plant_node
        parameters: {mode: lockstep, duration_min: 60.0, autostart: false,
                     lockstep_timeout_s: 10.0}
      - name: supervisor
        package: tank_supervisor
        executable: supervisor_node
        parameters: {structure: src_tracking, scenario: q3_plug, with_mpc: false,
                     fallback_on_lost_mpc: false}
      - {name: alarms, package: tank_alarms, executable: alarm_node}
      - {name: src_tank_1, package: tank_src_controllers, executable: src_node,
         parameters: {structure: src_tracking, tank: 1}}
      - {name: src_tank_2, package: tank_src_controllers, executable: src_node,
         parameters: {structure: src_tracking, tank: 2}}
      - {name: src_tank_3, package: tank_src_controllers, executable: src_node,
         parameters: {structure: src_tracking, tank: 3}}
