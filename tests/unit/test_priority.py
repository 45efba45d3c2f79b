"""services.priority in child processes (never this one): SCHED_FIFO for every thread,
those started later included; a refusal is a warning and normal scheduling, not an error."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import pytest

from services.priority import realtime

CHILD = """
import logging, os, sys, threading
logging.basicConfig(level=logging.INFO)
from services.priority import realtime
ok = realtime(int(sys.argv[1]), "child")
seen = []
t = threading.Thread(target=lambda: seen.append(os.sched_getscheduler(0)))
t.start(); t.join()
print(ok, os.sched_getscheduler(0) == os.SCHED_FIFO, seen[0] == os.SCHED_FIFO,
      os.sched_getparam(0).sched_priority)
"""


def _child(priority: int, prefix: tuple[str, ...] = ()) -> tuple[list[str], str]:
    done = subprocess.run(
        [*prefix, sys.executable, "-c", CHILD, str(priority)],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    return done.stdout.split(), done.stderr


def test_zero_leaves_scheduling_alone_and_out_of_range_is_refused() -> None:
    assert realtime(0, "test") is False
    with pytest.raises(ValueError, match="test: real-time priority 100"):
        realtime(100, "test")


@pytest.mark.skipif(not hasattr(os, "SCHED_FIFO"), reason="no SCHED_FIFO here")
def test_granted_for_every_thread_or_refused_with_a_warning() -> None:
    out, err = _child(7)
    if os.geteuid() == 0:
        assert out == ["True", "True", "True", "7"]
        assert "child: SCHED_FIFO priority 7" in err
    else:  # an unprivileged run may still be granted by an rtprio limit
        assert out[0] == out[1] == out[2]
        assert ("refused" in err) == (out[0] == "False")


SETPRIV = shutil.which("setpriv")


@pytest.mark.skipif(
    os.geteuid() != 0 or SETPRIV is None, reason="needs root and setpriv to drop CAP_SYS_NICE"
)
def test_a_process_without_the_right_runs_on_at_normal_priority() -> None:
    assert SETPRIV is not None
    drop = (SETPRIV, "--bounding-set=-sys_nice", "--inh-caps=-sys_nice")
    out, err = _child(7, drop)
    assert out == ["False", "False", "False", "0"]
    assert "child: real-time priority 7 refused" in err
