"""When the coordinator may stop the recorder after a run (tank_sim.recording.RecorderDrain).

The rule: a recorder heartbeat at least RECORDER_QUIET_S after both the end of the run and
the last change of its message count. Cases: the count still rising after the end (the last
sample's messages arriving late, as in the CI run whose bag lacked the last sample), a count
already final at the end, and no heartbeat since the end.
"""
import pytest

from tank_sim.recording import RecorderDrain, RECORDER_QUIET_S

END_S = 100.0
BEAT_S = 0.05


def beats(drain, start_s, counts):
    """Heartbeats every BEAT_S from start_s with the given message counts; drained() after each."""
    seen = []
    for i, count in enumerate(counts):
        drain.heard(start_s + i * BEAT_S, count)
        seen.append(drain.drained(END_S))
    return seen


@pytest.mark.parametrize('counts, first_drained', [
    # Final before the end: quiet from the end on, drained at the first beat >= 0.2 s later.
    ([50] * 10, 4),
    # Two late messages after the end: quiet only from their arrival (beat 2) on.
    ([48, 49, 50] + [50] * 10, 6),
])
def test_drained_only_after_a_quiet_spell_after_the_end(counts, first_drained):
    drain = RecorderDrain()
    drain.heard(END_S - 1.0, counts[0])
    seen = beats(drain, END_S, counts)
    assert seen.index(True) == first_drained, seen
    assert all(seen[first_drained:]), 'drained must hold once reached while the count holds'
    assert first_drained * BEAT_S >= RECORDER_QUIET_S - 1e-9


def test_not_drained_without_a_heartbeat_after_the_end():
    drain = RecorderDrain()
    for i in range(20):
        drain.heard(END_S - 2.0 + i * BEAT_S, 50)
    assert not drain.drained(END_S), 'beats before the end say nothing about late messages'


def test_a_new_message_ends_the_quiet_spell():
    drain = RecorderDrain()
    beats(drain, END_S, [50] * 6)
    assert drain.drained(END_S)
    drain.heard(END_S + 6 * BEAT_S, 51)
    assert not drain.drained(END_S), 'a message after the quiet spell: wait again'
