"""`mrc experiment` end to end: router, recorder, safety monitor and a round of services as
processes, one MCAP per trial, Table 2 printed; the logs alone give the same trials again."""

from __future__ import annotations

import json
import os
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from schemas.config import Config
from services.experiment.folder import read_manifest, study_folder, trial_files
from services.inprocess import run_inprocess
from services.trial import TrialSpec
from tests.support.procs import MRC, RT_PRIORITY
from tests.support.trials import write_course

pytestmark = pytest.mark.slow


def run_experiment(
    course: Path, out: Path, *args: str, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    """`mrc experiment --course COURSE --out OUT ARGS...`, which must succeed."""
    done = subprocess.run(
        [MRC, "experiment", "--course", str(course), "--out", str(out), *args],
        capture_output=True,
        text=True,
        timeout=240,
        check=False,
        env=env,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return done


def trial_logs(out: Path) -> list[Path]:
    """The latest study's trial logs under `out`, as its manifest names them, sorted."""
    study = study_folder(out)
    assert study is not None, f"no study folder in {out}: {sorted(out.iterdir())}"
    return sorted(trial_files(study))


def logged_config(log: Path) -> dict[str, Any]:
    """The configuration a trial's log says it ran with (its `mrc.run` metadata)."""
    with log.open("rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    return dict(json.loads(meta["mrc.run"]["config"]))


def write_config(path: Path, mass0: float) -> Path:
    path.write_text(f"robot:\n  mass0: {mass0}\n", encoding="utf-8")
    return path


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
    assert (out / "latest" / "fig10.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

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
    run_experiment(
        course, out, "--realtime", "--rt-priority", RT_PRIORITY,
        "--operators", "1", "--conditions", "a3", "--seed=2",
    )  # fmt: skip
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


@dataclass(frozen=True)
class TwoStudies:
    out: Path
    one: Path
    two: Path
    first: subprocess.CompletedProcess[str]
    second: subprocess.CompletedProcess[str]


@pytest.fixture(scope="module")
def two_studies(tmp_path_factory: pytest.TempPathFactory) -> TwoStudies:
    """The same trial twice into one folder: first with --config (M0 5.4 kg), then with
    MRC_CONFIG exported (M0 6.0 kg) and no --config."""
    tmp = tmp_path_factory.mktemp("two")
    course = write_course(tmp)
    out = tmp / "studies"
    args = ("--operators", "1", "--conditions", "a1", "--seed", "5")
    first = run_experiment(course, out, *args, "--config", str(write_config(tmp / "a.yaml", 5.4)))
    (one,) = (p for p in out.iterdir() if p.name != "latest")
    env = {**os.environ, "MRC_CONFIG": str(write_config(tmp / "env.yaml", 6.0))}
    second = run_experiment(course, out, *args, env=env)
    (two,) = (p for p in out.iterdir() if p.name not in ("latest", one.name))
    return TwoStudies(out, one, two, first, second)


def test_a_second_study_into_the_same_folder_reports_only_its_own_trials(
    two_studies: TwoStudies,
) -> None:
    """Each study gets its own folder and reports its own logs (the second once printed the
    first's, from file names it derived itself while the recorder wrote `-2` files)."""
    s = two_studies
    assert (s.out / "latest").resolve() == s.two.resolve()
    assert str(s.one) in s.first.stdout
    assert str(s.two) in s.second.stdout
    for study, mass0 in ((s.one, 5.4), (s.two, 6.0)):
        (entry,) = read_manifest(study).trials
        assert entry.file == "op01-a1-s5.mcap"  # the recorder's name, in the study's folder
        assert logged_config(study / entry.file)["robot"]["mass0"] == mass0

    def reported(target: Path) -> list[dict[str, Any]]:
        done = subprocess.run(
            [MRC, "report", str(target), "--format", "json"],
            capture_output=True, text=True, timeout=120, check=True,
        )  # fmt: skip
        return list(json.loads(done.stdout)["trials"])

    (latest,) = reported(s.out)  # the folder of studies stands for its latest study
    assert Path(latest["file"]).resolve() == (s.two / "op01-a1-s5.mcap").resolve()
    (older,) = reported(s.one)
    assert Path(older["file"]).resolve() == (s.one / "op01-a1-s5.mcap").resolve()


def test_the_configuration_a_trial_records_is_the_one_its_services_ran(
    two_studies: TwoStudies,
) -> None:
    """MRC_CONFIG exported and no --config: the study, every service and the logs agree on
    it (the services once ran the file while the logs recorded the defaults)."""
    [log] = trial_logs(two_studies.out)
    assert logged_config(log)["robot"]["mass0"] == 6.0
    config = json.loads((two_studies.two / "config.json").read_text(encoding="utf-8"))
    assert config["robot"]["mass0"] == 6.0
    # a1: the reference model's mass is M0 throughout, so it shows what the controller ran.
    with log.open("rb") as f:
        masses = {
            json.loads(msg.data)["mass"]
            for _s, ch, msg in make_reader(f).iter_messages()
            if ch.topic.endswith("/reference")
        }
    assert masses == {6.0}
