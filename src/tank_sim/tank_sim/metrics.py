r"""Metrics of a run (``metrics.json``), computed from a :class:`RunRecord` alone.

With samples ``k`` of length ``dt`` (rectangle rule, matching piecewise-constant flows):

* ``max_abs_level_dev_m[i] = max_k |h_i(t_k) - h_i^sp(t_k)|`` (final level included);
* ``iae_level_m_min[i] = sum_k |h_i(t_k) - h_i^sp(t_k)| dt``;
* ``tpm_response_min``: minutes from the first scenario event until ``q_0`` differs from its
  value just before that event by more than 1 kg/min (``None`` if it never does): the delay
  before the throughput manipulator moves, the report's criticism of SRC;
* ``throughput_loss_kg = sum_k max(0, c_k - q_N(t_k)) dt`` with the line's capacity
  ``c_k = min(min_j q_j^max, q_TPM^sp)``;
* ``flow_total_variation[j] = sum_k |q_j(t_{k+1}) - q_j(t_k)|`` [kg/min];
* ``overflow_events``, ``dry_events``: the plant's events ({t_min, tank});
* ``final_levels_m``, ``final_flows_kg_min``.
"""
from __future__ import annotations

from typing import Dict, Optional

from tank_sim.record import RunRecord

TPM_MOVE_THRESHOLD_KG_MIN = 1.0


def tpm_response_min(record: RunRecord, threshold: float = TPM_MOVE_THRESHOLD_KG_MIN
                     ) -> Optional[float]:
    """Minutes from the first disturbance until q_0 has moved by more than ``threshold``."""
    disturbances = record.disturbance_times
    if not disturbances:
        return None
    k_event = record.t_min.index(disturbances[0])
    before = record.flows[k_event - 1][0]
    for k in range(k_event, len(record)):
        if abs(record.flows[k][0] - before) > threshold:
            return record.t_min[k] - disturbances[0]
    return None


def compute_metrics(record: RunRecord) -> Dict:
    n, dt = record.n_tanks, record.dt_min
    max_dev = [0.0] * n
    iae = [0.0] * n
    loss = 0.0
    variation = [0.0] * (n + 1)
    for k, (levels, setpoints) in enumerate(zip(record.levels, record.level_setpoints)):
        for i in range(n):
            dev = abs(levels[i] - setpoints[i])
            max_dev[i] = max(max_dev[i], dev)
            iae[i] += dev * dt
        capacity = min(min(record.flow_maxima[k]), record.tpm_setpoint[k])
        loss += max(0.0, capacity - record.flows[k][n]) * dt
        if k:
            for j in range(n + 1):
                variation[j] += abs(record.flows[k][j] - record.flows[k - 1][j])
    if record.final_levels and record.level_setpoints:
        for i in range(n):
            max_dev[i] = max(max_dev[i], abs(record.final_levels[i]
                                             - record.level_setpoints[-1][i]))
    events = record.events
    metrics = {
        'structure': record.structure,
        'scenario': record.scenario,
        'n_tanks': n,
        'dt_min': dt,
        'duration_min': len(record) * dt,
        'max_abs_level_dev_m': max_dev,
        'iae_level_m_min': iae,
        'tpm_response_min': tpm_response_min(record),
        'throughput_loss_kg': loss,
        'flow_total_variation': variation,
        'overflow_events': [e for e in events if e['kind'] == 'overflow'],
        'dry_events': [e for e in events if e['kind'] == 'dry'],
        'final_levels_m': list(record.final_levels),
        'final_flows_kg_min': list(record.flows[-1]) if record.flows else [],
    }
    for name, values in record.diagnostics.items():
        if values:
            ordered = sorted(values)
            metrics[f'{name}_median'] = ordered[len(ordered) // 2]
            metrics[f'{name}_max'] = ordered[-1]
    return metrics
