# The line against a PLC over OPC UA (docs/plant_io.md): what scripts/run_system.py runs for
#   --structure src_tracking --scenario q3_plug --duration 60 --speed 60
#   --plant opc.tcp://127.0.0.1:4840 --plant-pki out/plc_client_pki
# The plant node is the PLC's I/O driver (backend opcua); its credentials come from the
# environment of run_host.py (TANK_PLC_USER, TANK_PLC_PASSWORD), never from this file.
# Run (a PLC, or scripts/plc_sim.py, listening at the endpoint and trusting the node):
#   scripts/run_host.py deploy/plc.yaml --host local --out out/plc_host
# Schema: docs/deployment.md (tank_launch.deployment).
name: plc
discovery:
  range: localhost
respawn: {restart: on-failure, respawn_delay_s: 0.5, max_restarts: 5}
parameters:
  n_tanks: 3
  dt_s: 10.0
  use_sim_time: true
hosts:
  - name: local
    nodes:
      - name: plant
        package: tank_plant
        executable: plant_node
        parameters: {mode: realtime, speed: 60.0, duration_min: 60.0, autostart: false,
                     lockstep_timeout_s: 10.0, backend: opcua,
                     endpoint: 'opc.tcp://127.0.0.1:4840', pki_dir: out/plc_client_pki}
      - name: supervisor
        package: tank_supervisor
        executable: supervisor_node
        parameters: {structure: src_tracking, scenario: q3_plug, with_mpc: false,
                     fallback_on_lost_mpc: true}
      - {name: alarms, package: tank_alarms, executable: alarm_node}
      - {name: src_tank_1, package: tank_src_controllers, executable: src_node,
         parameters: {structure: src_tracking, tank: 1}}
      - {name: src_tank_2, package: tank_src_controllers, executable: src_node,
         parameters: {structure: src_tracking, tank: 2}}
      - {name: src_tank_3, package: tank_src_controllers, executable: src_node,
         parameters: {structure: src_tracking, tank: 3}}
