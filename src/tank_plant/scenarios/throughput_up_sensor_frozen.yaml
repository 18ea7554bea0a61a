name: throughput_up_sensor_frozen
description: >-
  Throughput setpoint 4500 -> 6000 kg/min at 10 min while tank 1's level transmitter is frozen
  (holds its last reading) from 5 min to 65 min. Undetectable while the level stands still; the
  mass balance gives it away once the throughput change moves the level.
duration_min: 300
events:
  - {t_min: 5, kind: sensor, target: 1, mode: frozen}
  - {t_min: 10, kind: tpm_setpoint, value: 6000}
  - {t_min: 65, kind: sensor, target: 1, mode: ok}
