"""startup: how long `mrc` takes to start, against what Python, typer and Zenoh alone take.

Each repeat runs, one after the other (so that a busier moment of the machine falls on all
of them): a bare typer app's `--help` (a two-command script, the floor of any typer CLI),
`mrc --help`, `mrc report --help`, a bare Zenoh session (Python, `import zenoh`, a client
session opened to the bench's router and closed, with the settings mrc's bus gives a client),
and each service (`mrc controller`, `simulator`, `stick`, `safety`, `record`) from exec to
its liveliness token on the bench's router, after which it is stopped.

Wall time is from just before the exec to the process's exit (a command) or to the moment
the token reaches the bench (a service: timestamped first thing in Zenoh's callback). CPU
time is user + system of the child: from `os.wait4` for a command, from /proc/PID/stat when
the token arrives for a service (else, without /proc, its whole life's from the children's
rusage). The ratios are taken per repeat, wall over wall and CPU over CPU.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from services.bench.procs import BenchError, Procs, procs, wait_for
from services.bench.stats import Spread, spread
from services.launch.child import child_env, mrc_command

ROBOT = "bench"
TIMEOUT = 60.0  # s for a command to exit, or a service to show its token
FACTOR = 2.0  # the targets: within this many times their baseline

TYPER = "bare typer --help"
ZENOH = "bare zenoh session"
HELP = "mrc --help"
REPORT_HELP = "mrc report --help"
# (row, liveliness name, the command's arguments after `mrc`); {logs}: a folder for the recorder
SERVICES: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("mrc controller", "controller", ("controller",)),
    ("mrc simulator", "simulator", ("simulator",)),
    ("mrc stick", "stick", ("stick",)),
    ("mrc safety", "safety", ("safety",)),
    ("mrc record", "recorder", ("record", "--out", "{logs}")),
)
ROWS = (TYPER, HELP, REPORT_HELP, ZENOH, *(row for row, _, _ in SERVICES))

BARE_TYPER = '''"""A bare typer app: what any typer command line costs to start."""
import typer

app = typer.Typer(add_completion=False)


@app.command()
def hello(name: str = "world") -> None:
    """Say hello."""
    typer.echo(f"hello {name}")


@app.command()
def bye() -> None:
    """Say bye."""


app()
'''

# A client session to the router, configured as services.bus.settings.zenoh_config configures
# a client (no scouting, the router's endpoint, fail rather than wait for ever), without
# pydantic or anything of mrc: what Zenoh alone costs a service to join the bus.
BARE_ZENOH = """import sys
import zenoh

conf = zenoh.Config()
for key, value in (
    ("mode", '"client"'),
    ("scouting/multicast/enabled", "false"),
    ("connect/endpoints", '["%s"]' % sys.argv[1]),
    ("connect/timeout_ms", "10000"),
    ("connect/exit_on_failure", "true"),
):
    conf.insert_json5(key, value)
session = zenoh.open(conf)
session.close()
"""


@dataclass(frozen=True)
class Sample:
    """One run of one row: wall and CPU seconds."""

    wall: float
    cpu: float


@dataclass(frozen=True)
class StartupRow:
    """One command over the repeats; the ratios are per repeat against `baseline` (the bare
    typer app's, or that plus the bare Zenoh session's; None for a baseline itself)."""

    name: str
    wall_s: Spread
    cpu_s: Spread
    wall_ratio: Spread | None = None
    cpu_ratio: Spread | None = None
    baseline: str = ""


@dataclass(frozen=True)
class StartupResult:
    repeats: int
    rows: list[StartupRow]
    target: str = (
        f"mrc --help within {FACTOR:g}× the bare typer app; each service's token within "
        f"{FACTOR:g}× (bare typer + bare Zenoh session)"
    )


def run_command(argv: Sequence[str], log: Path, timeout: float = TIMEOUT) -> Sample:
    """Run `argv` to its end (output to `log`); its wall time and its user + system time."""
    with log.open("wb") as out:
        t0 = time.perf_counter()
        popen = subprocess.Popen(
            list(argv), stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
            env=child_env(), start_new_session=True,
        )  # fmt: skip
        killer = threading.Timer(timeout, popen.kill)
        killer.start()
        try:
            _, status, usage = os.wait4(popen.pid, 0)
        finally:
            killer.cancel()
        wall = time.perf_counter() - t0
    popen.returncode = os.waitstatus_to_exitcode(status)
    if popen.returncode != 0:
        code = popen.returncode
        how = f"killed after {timeout:g} s" if wall >= timeout else f"exited with {code}"
        tail = "\n".join(log.read_text(errors="replace").splitlines()[-15:])
        raise BenchError(f"{' '.join(argv)}: {how}; log {log}:\n{tail}")
    return Sample(wall, usage.ru_utime + usage.ru_stime)


def proc_cpu(pid: int) -> float | None:
    """User + system seconds process `pid` has used so far (None without /proc)."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text.rpartition(")")[2].split()  # from field 3 (state) on: utime is 14, stime 15
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


class Tokens:
    """The arrival of the one liveliness token being waited for: its time, and the CPU its
    process had used by then, both taken in Zenoh's callback."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._want: tuple[str, str] | None = None
        self._pid: int | None = None
        self.hit = threading.Event()
        self.at = 0.0
        self.cpu: float | None = None

    def expect(self, robot: str, service: str) -> None:
        with self._lock:
            self._want, self._pid, self.cpu = (robot, service), None, None
            self.hit.clear()

    def started(self, pid: int) -> None:
        with self._lock:
            self._pid = pid

    def on_change(self, robot: str, service: str, present: bool) -> None:
        now = time.perf_counter()
        if not present:
            return
        with self._lock:
            if self._want != (robot, service) or self.hit.is_set():
                return
            self.at = now
            self.cpu = proc_cpu(self._pid) if self._pid is not None else None
            self.hit.set()


def run_service(
    ps: Procs,
    tokens: Tokens,
    present: Callable[[str, str], bool],
    name: str,
    service: str,
    args: Sequence[str],
) -> Sample:
    """Start `mrc ARGS` (connected to the bench's router), wait for its token, stop it."""
    # The last repeat's token, until the router has dropped it.
    wait_for(lambda: not present(ROBOT, service), TIMEOUT, f"{name}: its last token to go")
    tokens.expect(ROBOT, service)
    deadline = time.monotonic() + TIMEOUT
    before = _children_cpu()
    t0 = time.perf_counter()
    p = ps.mrc(f"{service}-{len(ps.all)}", *args)
    tokens.started(p.pid)
    try:
        while not tokens.hit.wait(0.05):
            if not p.alive():
                raise BenchError(
                    f"{name} exited with {p.popen.returncode} before its liveliness token; "
                    f"log {p.log}:\n{p.tail()}"
                )
            if time.monotonic() > deadline:
                raise BenchError(f"{name}: no liveliness token within {TIMEOUT:g} s")
        wall = tokens.at - t0
        cpu = tokens.cpu
    finally:
        p.stop()
    if cpu is None:  # no /proc: the whole life's CPU, start-up and stop
        cpu = _children_cpu() - before
    return Sample(wall, cpu)


def _ratios(num: Sequence[Sample], den: Sequence[Sequence[Sample]]) -> tuple[Spread, Spread]:
    """Per repeat: the row's wall (CPU) over the sum of the baselines' wall (CPU)."""
    walls = [n.wall / sum(d[i].wall for d in den) for i, n in enumerate(num)]
    cpus = [n.cpu / sum(d[i].cpu for d in den) for i, n in enumerate(num)]
    return spread(walls), spread(cpus)


def summarise(samples: dict[str, list[Sample]]) -> list[StartupRow]:
    """The rows of the result from each row's samples (one per repeat, in order)."""
    typer, zenoh = samples[TYPER], samples[ZENOH]
    rows: list[StartupRow] = []
    for name in ROWS:
        got = samples[name]
        wall, cpu = spread([s.wall for s in got]), spread([s.cpu for s in got])
        if name in (TYPER, ZENOH):
            rows.append(StartupRow(name, wall, cpu))
            continue
        if name in (HELP, REPORT_HELP):
            base, baseline = [typer], "typer"
        else:
            base, baseline = [typer, zenoh], "typer + zenoh"
        wall_ratio, cpu_ratio = _ratios(got, base)
        rows.append(StartupRow(name, wall, cpu, wall_ratio, cpu_ratio, baseline))
    return rows


def run_startup(workdir: Path, repeats: int = 5) -> StartupResult:
    """Every row `repeats` times, interleaved; the services against a router of their own."""
    from services.bus.settings import BusSettings
    from services.launch.readiness import AliveWatcher

    workdir.mkdir(parents=True, exist_ok=True)
    typer_app = workdir / "bare_typer.py"
    typer_app.write_text(BARE_TYPER, encoding="utf-8")
    zenoh_script = workdir / "bare_zenoh.py"
    zenoh_script.write_text(BARE_ZENOH, encoding="utf-8")
    logs = workdir / "logs"
    mrc = list(mrc_command())
    samples: dict[str, list[Sample]] = {name: [] for name in ROWS}
    with procs(workdir) as ps:
        endpoint = ps.router()
        tokens = Tokens()
        watcher = AliveWatcher(BusSettings(connect=(endpoint,)), tokens.on_change)
        try:
            for _ in range(repeats):
                commands = (
                    (TYPER, [sys.executable, str(typer_app), "--help"]),
                    (HELP, [*mrc, "--help"]),
                    (REPORT_HELP, [*mrc, "report", "--help"]),
                    (ZENOH, [sys.executable, str(zenoh_script), endpoint]),
                )
                for name, argv in commands:
                    log = workdir / f"{name.replace(' ', '_')}.log"
                    samples[name].append(run_command(argv, log))
                for name, service, args in SERVICES:
                    full = [a.format(logs=logs) for a in args]
                    full += ["--robot", ROBOT, "--connect", endpoint]
                    got = run_service(ps, tokens, watcher.present, name, service, full)
                    samples[name].append(got)
        finally:
            watcher.close()
    return StartupResult(repeats=repeats, rows=summarise(samples))
