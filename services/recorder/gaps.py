"""Sequence-number bookkeeping per key: gaps (missing messages) and publisher restarts."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum


class SeqEvent(Enum):
    """What one sequence number says about the stream of its key."""

    FIRST = "first"  # the first message seen on the key
    NEXT = "next"  # exactly the one expected
    GAP = "gap"  # a jump forward: messages in between are missing
    RESTART = "restart"  # back to 0: the publisher restarted (not a gap)
    BACKWARDS = "backwards"  # a repeat or a step back other than to 0


@dataclass
class SeqTracker:
    """Last sequence number per key; `observe` classifies each new one.

    A jump from s to s + k (k > 1) counts k - 1 missing messages. Back to 0 is a restart and
    resets the count. Any other step back (a duplicate or reordering, which Zenoh's ordered
    transport should never produce) is reported but does not move the expectation backwards.
    """

    last: dict[str, int] = field(default_factory=dict)
    gaps: dict[str, int] = field(default_factory=dict)
    restarts: dict[str, int] = field(default_factory=dict)
    backwards: dict[str, int] = field(default_factory=dict)

    def observe(self, key: str, seq: int) -> tuple[SeqEvent, int]:
        """Classify `seq` on `key`; the second value is the number of missing messages."""
        prev = self.last.get(key)
        if prev is None:
            self.last[key] = seq
            return SeqEvent.FIRST, 0
        if seq == prev + 1:
            self.last[key] = seq
            return SeqEvent.NEXT, 0
        if seq > prev:
            missing = seq - prev - 1
            self.gaps[key] = self.gaps.get(key, 0) + missing
            self.last[key] = seq
            return SeqEvent.GAP, missing
        if seq == 0:
            self.restarts[key] = self.restarts.get(key, 0) + 1
            self.last[key] = 0
            return SeqEvent.RESTART, 0
        self.backwards[key] = self.backwards.get(key, 0) + 1
        return SeqEvent.BACKWARDS, 0


def count_gaps(seqs: dict[str, list[int]]) -> dict[str, int]:
    """Missing messages per key from each key's sequence numbers in order (for a log without
    the recorder's own count). Keys with no gap are left out."""
    t = SeqTracker()
    for key, values in seqs.items():
        for s in values:
            t.observe(key, s)
    return {k: v for k, v in t.gaps.items() if v}
