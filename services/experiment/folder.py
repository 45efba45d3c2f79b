"""A study's own folder: `ROOT/<UTC stamp>/` with its trial logs, its configuration and a
manifest (`study.json`) naming exactly the files its trials were recorded in, and
`ROOT/latest` pointing at the newest study, so that a report reads one study, never the
mixture of every study that was ever run into ROOT."""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from schemas.errors import LogError

MANIFEST = "study.json"
LATEST = "latest"
CONFIG = "config.json"
FORMAT = 1


@dataclass(frozen=True)
class TrialFile:
    run_id: str
    operator: str
    condition: str
    file: str  # relative to the study folder
    ended: str  # goal | timeout | abort | ... as the simulator said


@dataclass(frozen=True)
class Manifest:
    """What a study ran and where each trial's log is."""

    study: str  # the folder's name
    created: str  # ISO 8601, UTC
    course: str
    seed: int
    config: str  # file name of the configuration the services ran, in the folder
    software: str
    trials: list[TrialFile] = field(default_factory=list)
    format: int = FORMAT


def new_study_dir(root: Path, now: datetime | None = None) -> Path:
    """A new, empty folder for one study under `root`, named by its UTC start time (with a
    `-2`, `-3`... suffix if another study started in the same second)."""
    stamp = (now or datetime.now(UTC)).strftime("%Y%m%dT%H%M%SZ")
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise LogError(str(root), f"cannot create the study folder: {exc}") from exc
    n = 1
    while True:
        d = root / (stamp if n == 1 else f"{stamp}-{n}")
        try:
            d.mkdir()
        except FileExistsError:
            n += 1
            continue
        except OSError as exc:
            raise LogError(str(d), f"cannot create the study folder: {exc}") from exc
        return d


def point_latest(root: Path, study: Path) -> Path:
    """Make `root/latest` point at `study` (a relative symlink, replaced atomically)."""
    link = root / LATEST
    tmp = root / f".{LATEST}.{os.getpid()}"
    tmp.unlink(missing_ok=True)
    os.symlink(study.name, tmp, target_is_directory=True)
    os.replace(tmp, link)
    return link


def write_manifest(study: Path, manifest: Manifest) -> Path:
    path = study / MANIFEST
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(asdict(manifest), indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path


def read_manifest(study: Path) -> Manifest:
    path = study / MANIFEST
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        trials = [TrialFile(**t) for t in data.pop("trials")]
        return Manifest(**data, trials=trials)
    except OSError as exc:
        raise LogError(str(path), f"cannot read the study manifest: {exc}") from exc
    except (ValueError, TypeError, KeyError) as exc:
        raise LogError(str(path), f"not a study manifest: {exc}") from exc


def study_folder(path: Path) -> Path | None:
    """The study a directory stands for: itself if it holds a manifest, else the study its
    `latest` points at; None for a plain folder of logs."""
    if (path / MANIFEST).is_file():
        return path
    latest = path / LATEST
    if latest.is_dir() and (latest / MANIFEST).is_file():
        return latest.resolve()
    return None


def trial_files(study: Path) -> list[Path]:
    """The trial logs a study's manifest names, each of which must exist."""
    files = [study / t.file for t in read_manifest(study).trials]
    missing = [str(f) for f in files if not f.is_file()]
    if missing:
        raise LogError(str(study / MANIFEST), f"names logs that are not there: {missing}")
    return files
