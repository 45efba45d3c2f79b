"""The machine a benchmark ran on: CPUs, model, Python, Zenoh, load."""

from __future__ import annotations

import os
import platform
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path


@dataclass(frozen=True)
class Machine:
    cpus: int
    model: str
    python: str
    zenoh: str
    system: str
    load: tuple[float, float, float]  # 1, 5, 15 min load average when the run began

    def text(self) -> str:
        l1, l5, l15 = self.load
        return (
            f"{self.cpus} × {self.model}; Python {self.python}; eclipse-zenoh {self.zenoh}; "
            f"{self.system}; load {l1:.2f} {l5:.2f} {l15:.2f}"
        )


def cpu_model(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """The first `model name` of /proc/cpuinfo, else what platform knows."""
    try:
        for line in cpuinfo.read_text(encoding="utf-8", errors="replace").splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> Machine:
    try:
        zv = version("eclipse-zenoh")
    except PackageNotFoundError:
        zv = "?"
    try:
        load = os.getloadavg()
    except OSError:
        load = (float("nan"),) * 3
    return Machine(
        cpus=os.cpu_count() or 1,
        model=cpu_model(),
        python=platform.python_version(),
        zenoh=zv,
        system=f"{platform.system()} {platform.release()}",
        load=(float(load[0]), float(load[1]), float(load[2])),
    )
