"""Alarm performance from the alarm events of a run: ISA-18.2 section 16, EEMUA 191 (pure).

From the events (every state change, tank_alarms.machine) and the run's length:

* an **annunciation** is an entry into ``unacknowledged``;
* ``per_10min_mean``: annunciations per 10 minutes over the run;
* ``per_10min_peak``: the most in any of the run's consecutive 10-minute periods;
* ``flood_time_fraction``: the fraction of those periods with more than ``FLOOD_PER_10MIN``
  (10) annunciations (ISA-18.2: "percentage of 10-minute periods containing more than 10
  alarms", target under 1 %);
* ``chattering``: the alarms annunciated ``CHATTER_COUNT`` (3) times or more within
  ``CHATTER_WINDOW_MIN`` (1 min), ISA-18.2's measure of a chattering alarm;
* ``stale``: the alarms whose condition stood (in alarm, unacknowledged or not) without a
  break for longer than ``STALE_AFTER_MIN`` (24 h, EEMUA 191's standing alarm);
* ``priority_mix``: the fractions of the annunciations by priority, against the guideline of
  about 80 % low, 15 % medium, 5 % high (:data:`PRIORITY_LIMITS`: at most 10 % high and 25 %
  medium).

:func:`within_guideline` checks a run against these.
"""
from __future__ import annotations

from typing import Dict, List, Sequence

from tank_alarms.table import ACKNOWLEDGED, HIGH, MEDIUM, PRIORITIES, UNACKNOWLEDGED

PERIOD_MIN = 10.0
FLOOD_PER_10MIN = 10
FLOOD_TIME_FRACTION_MAX = 0.01
#: About one alarm per 10 min per operator in steady operation (EEMUA 191: "very likely to be
#: acceptable").
PER_10MIN_MEAN_MAX = 1.0
CHATTER_COUNT = 3
CHATTER_WINDOW_MIN = 1.0
STALE_AFTER_MIN = 24 * 60.0
#: The most of the annunciations a priority may take (the guideline's 5 % and 15 %, with
#: room for the few alarms of one run).
PRIORITY_LIMITS = {HIGH: 0.10, MEDIUM: 0.25}
_STANDING = (UNACKNOWLEDGED, ACKNOWLEDGED)


def annunciations(events: Sequence[dict]) -> List[dict]:
    """The events that annunciate an alarm (its entry into ``unacknowledged``)."""
    return [e for e in events if e['state'] == UNACKNOWLEDGED]


def alarm_kpis(events: Sequence[dict], duration_min: float) -> Dict[str, object]:
    """The KPIs of the module docstring for a run of ``duration_min`` minutes."""
    announced = annunciations(events)
    periods = max(1, int(-(-duration_min // PERIOD_MIN)))
    counts = [0] * periods
    for e in announced:
        counts[min(int(e['t_min'] // PERIOD_MIN), periods - 1)] += 1
    times: Dict[str, List[float]] = {}
    for e in announced:
        times.setdefault(e['id'], []).append(e['t_min'])
    chattering = sorted(name for name, ts in times.items()
                        if any(ts[j + CHATTER_COUNT - 1] - ts[j] <= CHATTER_WINDOW_MIN + 1e-9
                               for j in range(len(ts) - CHATTER_COUNT + 1)))
    stale = sorted(_stale(events, duration_min))
    total = len(announced)
    mix = {p: (sum(1 for e in announced if e['priority'] == p) / total if total else 0.0)
           for p in PRIORITIES}
    return {'annunciations': total,
            'per_10min_mean': total / (duration_min / PERIOD_MIN) if duration_min > 0 else 0.0,
            'per_10min_peak': max(counts),
            'flood_time_fraction': sum(1 for c in counts if c > FLOOD_PER_10MIN) / periods,
            'chattering': chattering, 'stale': stale, 'priority_mix': mix}


def _stale(events: Sequence[dict], duration_min: float) -> List[str]:
    standing_since: Dict[str, float] = {}
    stale = set()
    for e in sorted(events, key=lambda e: e['t_min']):
        if e['state'] in _STANDING:
            standing_since.setdefault(e['id'], e['t_min'])
        else:
            since = standing_since.pop(e['id'], None)
            if since is not None and e['t_min'] - since > STALE_AFTER_MIN:
                stale.add(e['id'])
    stale |= {name for name, since in standing_since.items()
              if duration_min - since > STALE_AFTER_MIN}
    return sorted(stale)


def within_guideline(kpis: Dict[str, object]) -> List[str]:
    """What breaks the guideline (module docstring), as sentences; [] if nothing does."""
    broken = []
    if kpis['flood_time_fraction'] >= FLOOD_TIME_FRACTION_MAX:
        broken.append(f"in flood {100 * kpis['flood_time_fraction']:.1f} % of the time")
    if kpis['per_10min_mean'] > PER_10MIN_MEAN_MAX:
        broken.append(f"{kpis['per_10min_mean']:.2f} alarms per 10 min on average")
    if kpis['chattering']:
        broken.append(f"chattering: {', '.join(kpis['chattering'])}")
    if kpis['stale']:
        broken.append(f"stale: {', '.join(kpis['stale'])}")
    mix = kpis['priority_mix']
    for priority, limit in PRIORITY_LIMITS.items():
        if mix[priority] > limit:
            broken.append(f'{100 * mix[priority]:.0f} % of the alarms are {priority} '
                          f'(at most {100 * limit:.0f} %)')
    return broken


#: The fields of each entry of alarms.json's ``alarms``.
EVENT_KEYS = ('t_min', 'id', 'kind', 'tank', 'priority', 'state', 'text', 'by')


def alarms_report(events: Sequence[dict], duration_min: float) -> Dict[str, object]:
    """A run's alarms as DIR/alarms.json has them: ``alarms`` (every annunciation and state
    change), the KPIs beside it, and ``guideline``: what breaks the guideline ([]: none)."""
    kpis = alarm_kpis(events, duration_min)
    return dict({'duration_min': duration_min,
                 'alarms': [{k: e.get(k) for k in EVENT_KEYS} for e in events]},
                **kpis, guideline=within_guideline(kpis))
