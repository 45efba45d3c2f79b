"""`mrc experiment` end to end: router, recorder, safety monitor and a round of services as
processes, one MCAP per trial, Table 2 printed; the logs alone give the same trials again."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from mcap.reader import make_reader

from schemas.config import Config
from services.inprocess import run_inprocess
from services.trial import TrialSpec
from tests.support.procs import MRC
from tests.support.trials import write_course

pytestmark = pytest.mark.slow


def run_experiment(course: Path, out: Path, *args: str) -> subprocess.CompletedProcess[str]:
    """`mrc experiment --course COURSE --out OUT ARGS...`, which must succeed."""
    done = subprocess.run(
        [MRC, "experiment", "--course", str(course), "--out", str(out), *args],
        capture_output=True,
        text=True,
        timeout=240,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return done


def trial_logs(out: Path) -> list[Path]:
    """A study's trial logs, sorted (not rec-*.mcap: messages outside any trial, such as a
    service's last words after `end`)."""
    return sorted(p for p in out.glob("*.mcap") if not p.name.startswith("rec-"))


def test_experiment_runs_trials_and_the_report_reads_them_back(tmp_path: Path) -> None:
    course = write_course(tmp_path)
    out = tmp_path / "study"
    done = run_experiment(course, out, "--operators", "2,7", "--conditions", "a1,a3", "--seed", "3")
    assert "Table 2" in done.stdout
    logs = trial_logs(out)
    assert [p.name for p in logs] == [
        "op02-a1-s3.mcap",
        "op02-a3-s3.mcap",
        "op07-a1-s3.mcap",
        "op07-a3-s3.mcap",
    ]
    assert (out / "fig10.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    report = subprocess.run(
        [MRC, "report", str(out), "--format", "json"],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    trials = {t["file"].rsplit("/", 1)[-1]: t for t in json.loads(report.stdout)["trials"]}
    assert set(trials) == {p.name for p in logs}

    # The same trials in-process (no bus): the logs must tell the same story.
    text = course.read_text(encoding="utf-8")
    for name, t in trials.items():
        op, cond = t["operator"], t["condition"]
        spec = TrialSpec(
            run_id=name.removesuffix(".mcap"),
            robot="x",
            operator=str(op),
            condition=cond,
            course_name=course.stem,
            course_text=text,
            seed=3,
        )
        (outcome,) = run_inprocess(Config(), [spec])
        if outcome.ended == "goal":
            assert t["control_time"] == pytest.approx(outcome.goal_t, abs=1e-9), name
        else:
            assert t["control_time"] is None, name


def test_realtime_trial_stamps_every_service_in_the_run_s_time(tmp_path: Path) -> None:
    """Real time: simulator, controller, stick reader and safety monitor stamp `t` from the
    run's start, so messages that arrive together carry about the same t."""
    course = write_course(tmp_path)
    out = tmp_path / "rt"
    run_experiment(course, out, "--realtime", "--operators", "1", "--conditions", "a3", "--seed=2")
    [log] = trial_logs(out)
    arrivals: dict[str, list[tuple[int, float]]] = {}
    with log.open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=True):
            if not channel.topic.startswith("mrc/"):
                continue  # the Foxglove scene and tf channels
            name = channel.topic.rsplit("/", 1)[-1]
            t = json.loads(message.data)["t"]
            arrivals.setdefault(name, []).append((message.log_time, t))
    truth = arrivals["truth"]
    assert len(truth) > 100

    def offsets(name: str) -> list[float]:
        """t of each `name` message less the t of the truth that arrived last before it."""
        out, j = [], 0
        for at, t in arrivals[name]:
            while j + 1 < len(truth) and truth[j + 1][0] <= at:
                j += 1
            if truth[j][0] <= at:
                out.append(t - truth[j][1])
        return out

    for name in ("stick", "motor", "reference"):
        off = sorted(offsets(name))
        assert off, name
        median = off[len(off) // 2]
        # Truth comes every 5 ms and a loaded machine delays a message by a few ms more
        # (measured: 1-3 ms; a stick reader stamping from its own start was 59 ms off).
        assert abs(median) < 0.02, f"{name}: t is {median:+.3f} s off the simulator's clock"
