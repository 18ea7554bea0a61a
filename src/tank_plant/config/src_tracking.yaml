# The report's settings for `src_tracking` (beyond the report (ch. 6): the internal signal tracks the applied flows).
# Generated from the node specs (tank_launch.parameter_files): do not edit.
# Every node of the line: ros2 run <pkg> <exe> --ros-args --params-file THIS_FILE
# (stations: add -p tank:=<i> or -r __node:=src_tank_<i>; see the README).
/**:
  ros__parameters:
    n_tanks: 3            # the report's three tanks
    dt_s: 10.0            # 10 s samples (the MPC's sampling time)
    q_max_kg_min: 9000.0  # every flow 0..9000 kg/min
    # areas_m2 / heights_m unset: pi*4^2 m^2 and 8 m per tank (8 m diameter)
plant:
  ros__parameters:
    mode: realtime
    speed: 60.0
supervisor:
  ros__parameters:
    structure: src_tracking
    fallback_structure: src_tracking
    with_mpc: false
    tpm_setpoint_kg_min: 4500.0  # q* = 4500 kg/min at the inlet
src_tank_1:
  ros__parameters:
    tank: 1
    structure: src_tracking
    tau_c_min: 3.0  # SIMC tau_c = 3 min, theta = 0 (appendix B)
src_tank_2:
  ros__parameters:
    tank: 2
    structure: src_tracking
    tau_c_min: 3.0  # SIMC tau_c = 3 min, theta = 0 (appendix B)
src_tank_3:
  ros__parameters:
    tank: 3
    structure: src_tracking
    tau_c_min: 3.0  # SIMC tau_c = 3 min, theta = 0 (appendix B)
