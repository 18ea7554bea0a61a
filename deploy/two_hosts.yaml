# Plant and supervisor on one host, the three stations on another (the case of issue 10),
# multicast discovery on the hosts' subnet. On each host:
#   plant host:     scripts/run_host.py deploy/two_hosts.yaml --host plant --out out/plant
#   stations host:  scripts/run_host.py deploy/two_hosts.yaml --host stations --out out/stations
# Start them in any order: the plant host (coordinator) starts the run once every node of
# both hosts beats and has matched its peers, and writes the outputs at the end; stop the
# stations host with Ctrl-C then. tests/test_system_hosts.py runs this file in two network
# namespaces with these addresses.
name: two_hosts
discovery:
  domain_id: 42
  range: subnet             # multicast discovery (239.255.0.1) on every interface
respawn: {restart: on-failure, respawn_delay_s: 0.5, max_restarts: 5}
parameters:
  n_tanks: 3
  dt_s: 10.0
  use_sim_time: true
hosts:
  - name: plant
    address: 10.77.0.1
    coordinator: true       # gates the start, records, ends the run, writes the outputs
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
  - name: stations
    address: 10.77.0.2
    nodes:
      - {name: src_tank_1, package: tank_src_controllers, executable: src_node,
         parameters: {structure: src_tracking, tank: 1}}
      - {name: src_tank_2, package: tank_src_controllers, executable: src_node,
         parameters: {structure: src_tracking, tank: 2}}
      - {name: src_tank_3, package: tank_src_controllers, executable: src_node,
         parameters: {structure: src_tracking, tank: 3}}
