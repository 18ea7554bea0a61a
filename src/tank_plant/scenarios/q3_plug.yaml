name: q3_plug
description: Plug in pipe 3 at 10 min, q3 maximum 4500 -> 3500 kg/min (report figures 14, 16 and 17).
duration_min: 300
events:
  - {t_min: 10, kind: flow_max, target: 3, value: 3500}
