name: plug_cleared
description: >-
  Plug in pipe 3 at 10 min (q3 maximum 3500 kg/min), removed at 150 min (back to the pipe's
  9000 kg/min): the bottleneck disappears and the TPM returns to the inlet.
duration_min: 300
events:
  - {t_min: 10, kind: flow_max, target: 3, value: 3500}
  - {t_min: 150, kind: flow_max, target: 3, value: 9000}
