# Three hosts that find each other through a Fast DDS discovery server (no multicast: for
# networks that drop it). The plant host starts fast-discovery-server on 10.77.0.1:11811
# before its nodes; every process gets ROS_DISCOVERY_SERVER=10.77.0.1:11811.
#   scripts/run_host.py deploy/discovery_server.yaml --host plant --out out/plant
#   scripts/run_host.py deploy/discovery_server.yaml --host stations_a --out out/a
#   scripts/run_host.py deploy/discovery_server.yaml --host stations_b --out out/b
# A firewall must let UDP 11811 through to the server host (docs/deployment.md).
name: discovery_server
discovery:
  domain_id: 43
  range: subnet
  server: {host: plant, port: 11811}
respawn: {restart: on-failure, respawn_delay_s: 0.5, max_restarts: 5}
parameters:
  n_tanks: 3
  dt_s: 10.0
  use_sim_time: true
hosts:
  - name: plant
    address: 10.77.0.1
    coordinator: true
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
  - name: stations_a
    address: 10.77.0.2
    nodes:
      - {name: src_tank_1, package: tank_src_controllers, executable: src_node,
         parameters: {structure: src_tracking, tank: 1}}
      - {name: src_tank_2, package: tank_src_controllers, executable: src_node,
         parameters: {structure: src_tracking, tank: 2}}
  - name: stations_b
    address: 10.77.0.3
    nodes:
      - {name: src_tank_3, package: tank_src_controllers, executable: src_node,
         parameters: {structure: src_tracking, tank: 3}}
