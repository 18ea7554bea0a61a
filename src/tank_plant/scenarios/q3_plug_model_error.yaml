name: q3_plug_model_error
description: >-
  The report's q3 plug (4500 -> 3500 kg/min at 10 min) with the controllers tuned and
  modelling with the report's A = 55.2655 m2 while the tanks have pi*4^2 = 50.27 m2
  (10 % model error, the report's own appendix B).
duration_min: 300
model_area_m2: 55.2655
events:
  - {t_min: 10, kind: flow_max, target: 3, value: 3500}
