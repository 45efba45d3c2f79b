"""Sequence gaps: a jump forward counts the missing messages; back to 0 is a restart."""

from __future__ import annotations

from services.recorder.gaps import SeqEvent, SeqTracker, count_gaps


def test_in_order_no_gap() -> None:
    t = SeqTracker()
    events = [t.observe("k", s)[0] for s in range(5)]
    assert events == [SeqEvent.FIRST] + [SeqEvent.NEXT] * 4
    assert t.gaps == {}


def test_jump_counts_missing() -> None:
    t = SeqTracker()
    got = [t.observe("k", s) for s in (0, 1, 5, 6, 10)]
    assert got[2] == (SeqEvent.GAP, 3)
    assert got[4] == (SeqEvent.GAP, 3)
    assert t.gaps == {"k": 6}


def test_first_message_need_not_be_zero() -> None:
    # A recorder that starts late sees a running publisher: not a gap.
    t = SeqTracker()
    assert t.observe("k", 1234) == (SeqEvent.FIRST, 0)
    assert t.observe("k", 1235) == (SeqEvent.NEXT, 0)


def test_back_to_zero_is_a_restart_not_a_gap() -> None:
    t = SeqTracker()
    for s in (0, 1, 2, 0, 1, 3):
        t.observe("k", s)
    assert t.restarts == {"k": 1}
    assert t.gaps == {"k": 1}  # only 2 is missing after the restart


def test_backwards_other_than_zero_does_not_move_expectation() -> None:
    t = SeqTracker()
    for s in (0, 1, 2):
        t.observe("k", s)
    assert t.observe("k", 1) == (SeqEvent.BACKWARDS, 0)
    assert t.observe("k", 3) == (SeqEvent.NEXT, 0)
    assert t.backwards == {"k": 1}
    assert t.gaps == {}


def test_keys_are_independent() -> None:
    assert count_gaps({"a": [0, 2], "b": [0, 1, 2], "c": [7, 10]}) == {"a": 1, "c": 2}
