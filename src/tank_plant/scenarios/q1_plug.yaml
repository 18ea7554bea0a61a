name: q1_plug
description: Plug in pipe 1 at 10 min, q1 maximum 4500 -> 2250 kg/min (report figures 13 and 15).
duration_min: 300
events:
  - {t_min: 10, kind: flow_max, target: 1, value: 2250}
