"""services.priority in child processes (never this one): SCHED_FIFO for every thread,
those started later included; a refusal is a warning and normal scheduling, not an error."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time

import pytest

from services.launch.child import Child, child_env, requested_priority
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


def test_the_priority_a_service_command_asks_for() -> None:
    assert requested_priority(["mrc", "router", "--rt-priority", "40"], {}) == 40
    assert requested_priority(["mrc", "router", "--rt-priority=41"], {}) == 41
    assert requested_priority(["mrc", "simulator"], {"MRC_RT_PRIORITY": "50"}) == 50
    # The command line wins over the environment, as typer's envvar fallback does.
    assert requested_priority(["x", "--rt-priority", "3"], {"MRC_RT_PRIORITY": "50"}) == 3
    for bad in ("", "fast", "0", "100", "-2"):
        assert requested_priority(["mrc", "controller"], {"MRC_RT_PRIORITY": bad}) == 0
    assert requested_priority(["mrc", "stick", "--rt-priority"], {}) == 0


PROBE = """
import os, sys, threading
seen = []
t = threading.Thread(target=lambda: seen.append(os.sched_getscheduler(0)))
t.start(); t.join()
print(os.sched_getscheduler(0) == os.SCHED_FIFO, seen[0] == os.SCHED_FIFO,
      os.sched_getparam(0).sched_priority)
"""


@pytest.mark.skipif(
    not hasattr(os, "SCHED_FIFO") or os.geteuid() != 0, reason="needs SCHED_FIFO and root"
)
@pytest.mark.parametrize("priority", [0, 9])
def test_a_child_runs_at_its_priority_from_its_first_line(priority: int) -> None:
    """Child(rt_priority=N): the interpreter is under SCHED_FIFO before its first line (as
    chrt starts it), and its threads with it; 0 leaves it at normal scheduling."""
    lines: list[str] = []
    child = Child(
        "probe",
        [sys.executable, "-c", PROBE],
        env=child_env(),
        on_line=lambda stream, text: lines.append(text) if stream == "out" else None,
        rt_priority=priority,
    )
    assert child.wait(timeout=60) == 0
    deadline = time.monotonic() + 10
    while not lines and time.monotonic() < deadline:
        time.sleep(0.01)
    on = str(priority > 0)
    assert lines == [f"{on} {on} {priority}"]


CONSOLE_CHILD = """
import logging, os
logging.basicConfig(level=logging.INFO)
from services.priority import normal
normal("console")
print(os.sched_getscheduler(0) == os.SCHED_OTHER)
"""


@pytest.mark.skipif(
    not hasattr(os, "SCHED_FIFO") or os.geteuid() != 0, reason="needs SCHED_FIFO and root"
)
@pytest.mark.skipif(shutil.which("chrt") is None, reason="needs chrt (util-linux)")
def test_normal_undoes_a_launchers_real_time_start() -> None:
    done = subprocess.run(
        ["chrt", "-f", "20", sys.executable, "-c", CONSOLE_CHILD],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    assert done.stdout.split() == ["True"]
    assert "console: normal scheduling" in done.stderr
