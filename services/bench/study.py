"""study: wall time of the README's main job, `mrc experiment` (10 operators × a1-a4 on the
corridor through the distributed system in lockstep), or of a quick one (2 operators ×
a1, a3), as a subprocess from start to exit, report and Fig. 10 included."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from services.bench.procs import BenchError, procs
from services.bench.stats import Spread, spread
from services.experiment.folder import study_folder, trial_files

FULL = ("10", "a1,a2,a3,a4")
QUICK = ("2", "a1,a3")


@dataclass(frozen=True)
class StudyResult:
    operators: int
    conditions: str
    trials: int
    repeats: int
    wall_seconds: Spread
    per_trial_seconds: Spread
    out: str  # the last repeat's logs (for `report`)
    target: str = "the default study in under 3 minutes"


def run_study(workdir: Path, quick: bool = False, repeats: int = 1) -> StudyResult:
    operators, conditions = QUICK if quick else FULL
    walls: list[float] = []
    trials = 0
    out = workdir
    for r in range(repeats):
        out = workdir / f"repeat{r + 1}"
        with procs(workdir / f"repeat{r + 1}-proc") as ps:
            t0 = time.perf_counter()
            p = ps.mrc(
                "experiment",
                "experiment",
                "--operators",
                operators,
                "--conditions",
                conditions,
                "--out",
                str(out),
            )
            code = p.wait_exit(3600.0)
            walls.append(time.perf_counter() - t0)
            if code != 0:
                raise BenchError(f"mrc experiment exited with {code}; log {p.log}:\n{p.tail()}")
        # The study's own folder (`latest`) names one file per trial in its manifest.
        study = study_folder(out)
        if study is None:
            raise BenchError(f"mrc experiment left no study folder in {out}")
        out = study
        trials = len(trial_files(study))
    n = int(operators) * len(conditions.split(","))
    if trials != n:
        raise BenchError(f"mrc experiment wrote {trials} trial logs in {out}, not {n}")
    return StudyResult(
        operators=int(operators),
        conditions=conditions,
        trials=trials,
        repeats=repeats,
        wall_seconds=spread(walls),
        per_trial_seconds=spread([w / n for w in walls]),
        out=str(out),
    )
