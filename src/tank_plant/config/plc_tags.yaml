# Tag map of the line on a PLC (tank_plant.tag_map, docs/plant_io.md): which OPC UA node
# carries each signal. This one is the PLC simulator's address space (ros2 run tank_plant
# plc_sim); for another PLC copy it and name its nodes (-p tag_map:=FILE).
#
# A node is a NodeId string: "s=NAME" or "i=NUMBER" in the namespace below, or with its own
# "ns=INDEX;..." (a full NodeId). A per-tank entry is a template with {i} = 1..N, or a list
# of N NodeIds; a per-flow entry a template with {j} = 0..N, or a list of N + 1.
namespace: urn:tank-line:plc
# The PLC's clock [s]: the line's samples and stamps follow it.
sim_time: s=TankLine.SimTime
tanks:
  # Level transmitter [m]; its status code is the reading's quality.
  level: s=TankLine.Tank{i}.Level
  # Optional, simulators only: the true level [m] (the plant-only topic; else the readings).
  true_level: s=TankLine.Tank{i}.TrueLevel
flows:
  # Written each sample [kg/min].
  setpoint: s=TankLine.Flow{j}.Setpoint
  # Flow meter [kg/min]: what the valve passed.
  delivered: s=TankLine.Flow{j}.Delivered
# Optional: the PLC's own state.
status:
  mode: s=TankLine.Status.Mode              # 'run' or 'safe' (its watchdog's safe state)
  watchdog_s: s=TankLine.Status.WatchdogS   # the setpoints' keepalive is a third of it
  speed: s=TankLine.Status.Speed            # simulated s per wall s (a real PLC: absent, 1)
  tank_count: s=TankLine.Status.TankCount   # checked against the line's n_tanks
