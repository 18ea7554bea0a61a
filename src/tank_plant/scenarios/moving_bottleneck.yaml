name: moving_bottleneck
description: >-
  The bottleneck moves: plug in pipe 3 at 10 min (3500 kg/min), then a tighter plug in pipe 1
  at 100 min (2250 kg/min), both cleared at 200 min.
duration_min: 300
events:
  - {t_min: 10, kind: flow_max, target: 3, value: 3500}
  - {t_min: 100, kind: flow_max, target: 1, value: 2250}
  - {t_min: 200, kind: flow_max, target: 1, value: 9000}
  - {t_min: 200, kind: flow_max, target: 3, value: 9000}
