"""Real-time scheduling for the processes on a real-time control path (router, simulator or
motor driver, controller).

Under Linux's default scheduler a 1 kHz loop that shares two cores with five other
processes wakes late by milliseconds; under SCHED_FIFO it runs as soon as it is runnable
(`mrc bench loop`: period jitter p99 2.1 → 0.26 ms, misses 940 → 14 per 10,000). Lockstep
gains nothing (its tick is a chain of hand-offs, not a deadline) and runs slower, so only
real-time runs should ask for it.

Call `realtime` before the process starts threads (before the bus opens): threads inherit
their creator's policy, so Zenoh's runtime threads get it too. The service commands call it
first of all, before they import their service: on two cores that the running loops keep
busy under SCHED_FIFO, a process starting at normal priority gets the 5 % that Linux keeps
for it (sched_rt_runtime_us), and its second of imports took a stick reader 40-60 s.
Without the right (root, CAP_SYS_NICE or an rtprio limit) the process runs on at normal
priority and says so.
"""

from __future__ import annotations

import contextlib
import logging
import os

log = logging.getLogger("mrc.priority")

MAX_PRIORITY = 99
_asked: dict[int, bool] = {}  # priorities this process asked for, and whether granted


def realtime(priority: int, who: str) -> bool:
    """SCHED_FIFO at `priority` (1-99) for every thread of this process; 0 does nothing.
    Whether it was granted; a refusal is logged, not raised."""
    if priority == 0:
        return False
    if not 1 <= priority <= MAX_PRIORITY:
        raise ValueError(f"{who}: real-time priority {priority} is not in 1..{MAX_PRIORITY}")
    if priority in _asked:
        return _asked[priority]  # asked before the threads started: they inherited it
    _asked[priority] = _set_fifo(priority, who)
    return _asked[priority]


def _set_fifo(priority: int, who: str) -> bool:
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


def normal(who: str) -> None:
    """Back to normal scheduling for every thread of this process, if a launcher started it
    under SCHED_FIFO (the console page: beside the loops its frames took a browser's CPU)."""
    fifo, other = getattr(os, "SCHED_FIFO", None), getattr(os, "SCHED_OTHER", None)
    if fifo is None or other is None or not hasattr(os, "sched_getscheduler"):
        return
    try:
        tasks = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tasks = [0]
    changed = False
    for tid in tasks:
        with contextlib.suppress(OSError):
            if os.sched_getscheduler(tid) == fifo:
                os.sched_setscheduler(tid, other, os.sched_param(0))
                changed = True
    _asked.clear()
    if changed:
        log.info("%s: normal scheduling", who)
