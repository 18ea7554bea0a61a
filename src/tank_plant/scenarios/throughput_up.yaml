name: throughput_up
description: Throughput setpoint (TPM at the inlet) 4500 -> 6000 kg/min at 10 min.
duration_min: 300
events:
  - {t_min: 10, kind: tpm_setpoint, value: 6000}
