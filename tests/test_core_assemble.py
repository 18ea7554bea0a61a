"""The record's assembly from a run's messages (tank_sim.assemble.RecordAssembler).

The coordinator asks ``complete(steps)`` after every message it takes, so the assembler must
not look at the whole run each time: at 1,800 samples (the report's 300 min) that was 1.8
million row checks per run, 12 s of the coordinator's 26 s of CPU in a 3-tank composed
lockstep run, beside the line on a 2-core machine. Counted, not timed: the rows it looks at.

And the answers must be those of looking at every row from the first: rows are settled in
order, a gap (``gaps``: a PLC's skipped sample) is settled once the levels of two samples
later are in, and a part that first appears late in the run (true levels, disturbances: a
bag from before they existed has none) makes every row need it.
"""
import itertools

import pytest

from tank_sim.assemble import RecordAssembler

DT_S = 10.0
STEPS = 600


def parts_of(k):
    """The messages of sample k, as the plant and supervisor send them (one per call)."""
    t_s = k * DT_S
    return [
        lambda a: a.add_levels(t_s, [4.0] * 3),
        lambda a: a.add_true_levels(t_s, [4.0] * 3),
        lambda a: a.add_disturbances(t_s, [0.0] * 3),
        lambda a: a.add_conditions(t_s, [9000.0] * 4, 4500.0, [4.0] * 3),
        lambda a: a.add_applied(t_s, [4500.0 + k] * 4),
        lambda a: a.add_maxima(t_s, [9000.0] * 4),
    ]


class Brute:
    """The rule, row by row from the first, at every question (what the assembler answers)."""

    def __init__(self, assembler):
        self.a = assembler

    def row_complete(self, k):
        a = self.a
        tables = [(a.levels, k), (a.conditions, k), (a.applied, k + 1), (a.maxima, k + 1)]
        tables += [(a.true_levels, k)] if a.true_levels else []
        tables += [(a.leaks, k)] if a.leaks else []
        return all(key in table for table, key in tables) or (
            a.gaps and bool(a.levels) and max(a.levels) >= k + 2)

    def complete(self, steps):
        return all(self.row_complete(k) for k in range(steps)) and steps in self.a.levels

    def last_complete_sample(self):
        k = next(k for k in itertools.count() if not self.row_complete(k))
        return k if k in self.a.levels else max(k - 1, 0)


def test_asking_after_every_message_looks_at_each_row_a_few_times(monkeypatch):
    calls = {'rows': 0}
    row_in = RecordAssembler._row_in

    def counted(self, k):
        calls['rows'] += 1
        return row_in(self, k)
    monkeypatch.setattr(RecordAssembler, '_row_in', counted)
    a = RecordAssembler(3, DT_S)
    for k in range(STEPS + 1):
        for add in parts_of(k):
            add(a)
            a.complete(STEPS)
    assert a.complete(STEPS)
    messages = 6 * (STEPS + 1)
    assert calls['rows'] <= messages + 2 * STEPS, \
        f'{calls["rows"]} row checks for {messages} questions on {STEPS} rows'


@pytest.mark.parametrize('gaps', [False, True])
@pytest.mark.parametrize('seed', [0, 1, 2])
def test_the_answers_are_those_of_every_row_from_the_first(gaps, seed):
    """Messages out of order (a sample's parts shuffled within a few samples), samples
    skipped (a PLC's link down), and true levels and disturbances first seen late."""
    import random
    rng = random.Random(seed)
    skipped = set(rng.sample(range(5, 60), 6))
    messages = []
    for k in range(80):
        if k in skipped:
            continue
        parts = parts_of(k)
        if k < 7:      # the first samples without truth and disturbances, as an old bag
            parts = [p for i, p in enumerate(parts) if i not in (1, 2)]
        messages += [(k + rng.uniform(0.0, 3.0), add) for add in parts]
    messages.sort(key=lambda m: m[0])
    a = RecordAssembler(3, DT_S, gaps=gaps)
    brute = Brute(a)
    for steps in (10, 40, 75):
        assert a.complete(steps) == brute.complete(steps)
    for _when, add in messages:
        add(a)
        for steps in (10, 40, 75):
            assert a.complete(steps) == brute.complete(steps), (steps, len(a.levels))
        assert a.last_complete_sample() == brute.last_complete_sample()


def test_a_row_needs_truth_and_disturbances_once_the_run_has_them():
    """The parts a row needs, as the brute rule above takes them."""
    a = RecordAssembler(3, DT_S)
    assert [name for name, _table, _key in a._row_parts(0)] == \
        ['levels', 'conditions', 'applied flows', 'applied flow maxima']
    a.add_true_levels(0.0, [4.0] * 3)
    a.add_disturbances(0.0, [0.0] * 3)
    assert [name for name, _t, _k in a._row_parts(0)][-2:] == ['true levels', 'disturbances']
