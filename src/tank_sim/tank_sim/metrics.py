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
* ``final_levels_m``, ``final_flows_kg_min``;
* ``oscillation_load_disturbances[i]``, ``limit_cycle[i]``, ``limit_cycle_any``: Hagglund's
  (1995) oscillation detection on each tank's control error ``e = h - h^sp`` (the true
  levels ``h1..hN``, so that sensor noise, which the loop cannot follow, is not an
  oscillation). The IAE of ``e`` between two consecutive zero crossings is computed
  (rectangle rule); one above ``IAE_lim`` is a *load disturbance*; a limit cycle is detected
  when more than ``n_lim`` load disturbances occur within a supervision window ``T_sup``
  (sliding, by the time of the crossing that ends each one). Parameters and their rule:

  - ``IAE_lim = 2 a / omega_u`` (Hagglund: the IAE of half a period of a sine of amplitude
    ``a`` at frequency ``omega_u``), with the acceptable amplitude ``a = 0.02 m`` (a level
    swing that matters for level control: a fifth of the 0.1 m a plug's inflow step gives,
    docs/structures.md section 2) and ``omega_u = 1 / tau_c`` [rad/min] from the loops'
    SIMC closed-loop time constant ``tau_c = 3 min``: ``IAE_lim = 0.12 m min``;
  - ``n_lim = 10`` (Hagglund's value);
  - ``T_sup = 5 T_u = 5 (2 pi / omega_u) = 94.2 min``: a cycle of period ``T`` gives
    ``2 T_sup / T`` load disturbances per window, so periods below ``T_u`` = 18.8 min with
    half-period IAEs above ``IAE_lim`` are detected; a step response (one overshoot, at
    most two crossings) never is.

  ``oscillation_load_disturbances[i]`` is the largest count in any window of tank ``i``;
* ``flow_swing_reversals[j]``: the valves' side of a limit cycle, which the levels need not
  show (moving_bottleneck unmeasured chattered with the level errors on one side of zero). A
  *swing* is a run of moves of one sign of ``q_j``; one larger than ``SWING_KG_MIN`` that
  follows a large swing of the other sign is a reversal; the count is the largest number of
  reversals in any window ``T_sup``, a limit cycle when above ``n_lim``. ``SWING_KG_MIN`` =
  1000 kg/min: about 4 standard deviations of the move that 0.01 m of white reading noise
  makes through the report's SIMC gain unfiltered (``sqrt(2) 0.01 m K_c`` = 237 kg/min), so
  the report's structures on a noisy reading are not cycling (their valves chatter: that is
  ``flow_total_variation``), and a plug's step is one swing, not a reversal;
* ``limit_cycle``: either of the two detected, on any tank or flow;
* ``flow_reversals[j]``: a simpler count: sign reversals between consecutive moves of
  ``q_j`` larger than ``REVERSAL_MOVE_KG_MIN`` (50 kg/min, about 1 % of the nominal flow).
"""
from __future__ import annotations

import math
from typing import Dict, List, Optional, Sequence

from tank_sim.record import RunRecord

TPM_MOVE_THRESHOLD_KG_MIN = 1.0

#: Hagglund's oscillation detection (module docstring): acceptable amplitude [m], the
#: loops' closed-loop time constant [min], load disturbances per window, window [min].
OSCILLATION_AMPLITUDE_M = 0.02
OSCILLATION_TAU_C_MIN = 3.0
OSCILLATION_IAE_LIMIT_M_MIN = 2.0 * OSCILLATION_AMPLITUDE_M * OSCILLATION_TAU_C_MIN
OSCILLATION_N_LIMIT = 10
OSCILLATION_SUPERVISION_MIN = 5.0 * 2.0 * math.pi * OSCILLATION_TAU_C_MIN
#: Flow moves smaller than this are ignored when counting reversals [kg/min].
REVERSAL_MOVE_KG_MIN = 50.0
#: A flow swing larger than this, against the last large one, is a reversal [kg/min].
SWING_KG_MIN = 1000.0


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


def load_disturbance_times(errors_m: Sequence[float], t_min: Sequence[float], dt_min: float,
                           iae_limit_m_min: float = OSCILLATION_IAE_LIMIT_M_MIN
                           ) -> List[float]:
    """Times [min] of the zero crossings of ``errors_m`` that end a half-period whose IAE
    (rectangle rule, ``dt_min``) exceeds ``iae_limit_m_min`` [m min] (Hagglund's load
    disturbances). Exact zeros belong to no half-period; the last, unfinished one counts
    only once it ends, so a single step response gives at most its overshoot."""
    times = []
    sign, iae = 0, 0.0
    for e, t in zip(errors_m, t_min):
        s = (e > 0) - (e < 0)
        if s and sign and s != sign:
            if iae > iae_limit_m_min:
                times.append(t)
            iae = 0.0
        if s:
            sign = s
        iae += abs(e) * dt_min
    return times


def max_in_window(times: Sequence[float], window_min: float) -> int:
    """The largest number of ``times`` (sorted) within any window of ``window_min``."""
    best, first = 0, 0
    for last, t in enumerate(times):
        while t - times[first] > window_min:
            first += 1
        best = max(best, last - first + 1)
    return best


def flow_reversals(flows: Sequence[float], threshold_kg_min: float = REVERSAL_MOVE_KG_MIN
                   ) -> int:
    """Sign reversals between consecutive moves of one flow larger than the threshold."""
    count, last = 0, 0
    for a, b in zip(flows, flows[1:]):
        move = b - a
        if abs(move) > threshold_kg_min:
            s = 1 if move > 0 else -1
            count += last != 0 and s != last
            last = s
    return count


def swing_reversal_times(flows: Sequence[float], t_min: Sequence[float],
                         swing_kg_min: float = SWING_KG_MIN) -> List[float]:
    """Times [min] at which a swing (a run of same-sign moves) larger than ``swing_kg_min``
    ends that reverses the last such swing (module docstring)."""
    times = []
    last_sign, run_sign, run = 0, 0, 0.0
    moves = [(float(b - a), t) for a, b, t in zip(flows, flows[1:], t_min[1:])]
    for k, (move, t) in enumerate(moves + [(0.0, t_min[-1] if t_min else 0.0)]):
        sign = (move > 0) - (move < 0)
        if sign == run_sign and k < len(moves):
            run += move
            continue
        if run_sign and abs(run) > swing_kg_min:
            if last_sign and run_sign != last_sign:
                times.append(t)
            last_sign = run_sign
        run_sign, run = sign, move
    return times


def oscillation_metrics(record: RunRecord) -> Dict:
    """Hagglund's limit-cycle detection per tank and the flow reversals (docstring)."""
    n, dt = record.n_tanks, record.dt_min
    counts = []
    for i in range(n):
        errors = [levels[i] - setpoints[i]
                  for levels, setpoints in zip(record.levels, record.level_setpoints)]
        counts.append(max_in_window(load_disturbance_times(errors, record.t_min, dt),
                                    OSCILLATION_SUPERVISION_MIN))
    columns = [[row[j] for row in record.flows] for j in range(n + 1)]
    swings = [max_in_window(swing_reversal_times(q, record.t_min),
                            OSCILLATION_SUPERVISION_MIN) for q in columns]
    return {
        'oscillation_load_disturbances': counts,
        'flow_swing_reversals': swings,
        'limit_cycle': any(c > OSCILLATION_N_LIMIT for c in counts + swings),
        'flow_reversals': [flow_reversals(q) for q in columns],
    }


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
        # The last row's end (a record with gaps, of a line against a PLC, has fewer rows).
        'duration_min': (round(record.t_min[-1] / dt) + 1) * dt if len(record) else 0.0,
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
    metrics.update(oscillation_metrics(record))
    for name, values in record.diagnostics.items():
        if values:
            ordered = sorted(values)
            metrics[f'{name}_median'] = ordered[len(ordered) // 2]
            metrics[f'{name}_max'] = ordered[-1]
    return metrics
