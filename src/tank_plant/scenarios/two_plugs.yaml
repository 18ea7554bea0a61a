name: two_plugs
description: >-
  Two plugs at once at 10 min: pipe 1 down to 4000 kg/min and pipe 3 down to 3500 kg/min;
  pipe 3 is the bottleneck.
duration_min: 300
events:
  - {t_min: 10, kind: flow_max, target: 1, value: 4000}
  - {t_min: 10, kind: flow_max, target: 3, value: 3500}
