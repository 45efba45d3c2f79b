"""Real-time scheduling for the processes on a real-time control path (router, simulator or
motor driver, controller).

Under Linux's default scheduler a 1 kHz loop that shares two cores with five other
processes wakes late by milliseconds; under SCHED_FIFO it runs as soon as it is runnable
(`mrc bench loop`: period jitter p99 2.1 → 0.26 ms, misses 940 → 14 per 10,000). Lockstep
gains nothing (its tick is a chain of hand-offs, not a deadline) and runs slower, so only
real-time runs should ask for it.

Call `realtime` before the process starts threads (before the bus opens): threads inherit
their creator's policy, so Zenoh's runtime threads get it too. Without the right (root,
CAP_SYS_NICE or an rtprio limit) the process runs on at normal priority and says so.
"""

from __future__ import annotations

import logging
import os

log = logging.getLogger("mrc.priority")

MAX_PRIORITY = 99


def realtime(priority: int, who: str) -> bool:
    """SCHED_FIFO at `priority` (1-99) for every thread of this process; 0 does nothing.
    Whether it was granted; a refusal is logged, not raised."""
    if priority == 0:
        return False
    if not 1 <= priority <= MAX_PRIORITY:
        raise ValueError(f"{who}: real-time priority {priority} is not in 1..{MAX_PRIORITY}")
    fifo = getattr(os, "SCHED_FIFO", None)
    if fifo is None or not hasattr(os, "sched_setscheduler"):
        log.warning("%s: no SCHED_FIFO on this system; normal priority", who)
        return False
    param = os.sched_param(priority)
    try:
        tasks = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tasks = [0]
    try:
        for tid in tasks:
            try:
                os.sched_setscheduler(tid, fifo, param)
            except ProcessLookupError:  # the thread ended meanwhile
                continue
    except PermissionError:
        log.warning(
            "%s: real-time priority %d refused (needs root, CAP_SYS_NICE or an rtprio "
            "limit); normal priority",
            who,
            priority,
        )
        return False
    log.info("%s: SCHED_FIFO priority %d", who, priority)
    return True
