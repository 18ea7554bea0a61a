name: q3_plug_leak
description: >-
  Unmeasured leak of 300 kg/min out of tank 2 at 10 min, then the report's q3 plug
  (4500 -> 3500 kg/min) at 60 min. No controller is told of the leak.
duration_min: 300
events:
  - {t_min: 10, kind: leak, target: 2, value: 300}
  - {t_min: 60, kind: flow_max, target: 3, value: 3500}
