# Plant + supervisor / stations / MPC + standbys on three hosts, in real time (x60), the MPC
# structure with the stations as its fallback. Multicast discovery on the hosts' subnet.
#   scripts/run_host.py deploy/three_hosts.yaml --host plant --out out/plant --record out/bag
#   scripts/run_host.py deploy/three_hosts.yaml --host stations --out out/stations
#   scripts/run_host.py deploy/three_hosts.yaml --host control --out out/control
# The standbys (`role: standby`) compute every sample silently from the same inputs and take
# over when their primary's answer to a sample is missing `takeover_s` after its inputs
# (60 % of the 1/6 s sample period); a returning primary
# comes back as standby until /tank_line/cmd/drive names it (README, "Hot standby").
name: three_hosts
discovery:
  domain_id: 44
  range: subnet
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
        parameters: {mode: realtime, speed: 60.0, duration_min: 30.0, autostart: false}
      - name: supervisor
        package: tank_supervisor
        executable: supervisor_node
        parameters: {structure: mpc, scenario: q3_plug, with_mpc: true, with_standbys: true,
                     fallback_on_lost_mpc: true}
      - {name: alarms, package: tank_alarms, executable: alarm_node}
  - name: stations
    address: 10.77.0.2
    nodes:
      # A neighbour's demand is replaced after half a sample period (10 s / 60 / 2).
      - {name: src_tank_1, package: tank_src_controllers, executable: src_node,
         parameters: {structure: src_tracking, tank: 1, neighbour_timeout_s: 0.0833,
                      takeover_s: 0.1}}
      - {name: src_tank_2, package: tank_src_controllers, executable: src_node,
         parameters: {structure: src_tracking, tank: 2, neighbour_timeout_s: 0.0833,
                      takeover_s: 0.1}}
      - {name: src_tank_3, package: tank_src_controllers, executable: src_node,
         parameters: {structure: src_tracking, tank: 3, neighbour_timeout_s: 0.0833,
                      takeover_s: 0.1}}
  - name: control
    address: 10.77.0.3
    nodes:
      - {name: mpc, package: tank_mpc, executable: mpc_node,
         parameters: {conditions_timeout_s: 0.0833, takeover_s: 0.1}}
      - {name: mpc_standby, package: tank_mpc, executable: mpc_node,
         parameters: {conditions_timeout_s: 0.0833, takeover_s: 0.1, role: standby}}
      - {name: src_tank_1_standby, package: tank_src_controllers, executable: src_node,
         parameters: {structure: src_tracking, tank: 1, neighbour_timeout_s: 0.0833,
                      takeover_s: 0.1, role: standby}}
      - {name: src_tank_2_standby, package: tank_src_controllers, executable: src_node,
         parameters: {structure: src_tracking, tank: 2, neighbour_timeout_s: 0.0833,
                      takeover_s: 0.1, role: standby}}
      - {name: src_tank_3_standby, package: tank_src_controllers, executable: src_node,
         parameters: {structure: src_tracking, tank: 3, neighbour_timeout_s: 0.0833,
                      takeover_s: 0.1, role: standby}}
