name: q3_plug_sensor_stuck
description: >-
  The report's q3 plug (4500 -> 3500 kg/min at 10 min) while tank 2's level transmitter fails
  at 4 mA (reads 0 m) from 30 min to 90 min. The controllers are not told: they must find the
  impossible reading and control on their estimate meanwhile.
duration_min: 300
events:
  - {t_min: 10, kind: flow_max, target: 3, value: 3500}
  - {t_min: 30, kind: sensor, target: 2, mode: stuck, value: 0.0}
  - {t_min: 90, kind: sensor, target: 2, mode: ok}
