name: q3_plug_noise
description: >-
  The report's q3 plug (4500 -> 3500 kg/min at 10 min) with level measurement noise
  sigma = 0.01 m (seed 1) on every tank.
duration_min: 300
noise_m: 0.01
seed: 1
events:
  - {t_min: 10, kind: flow_max, target: 3, value: 3500}
