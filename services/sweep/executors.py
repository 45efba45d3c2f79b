"""Where a sweep's batches run: this process, local worker processes, or Dask.

Each executor calls `on_done` in this process as batches finish, in any order; the rows do
not depend on which ran where (the table is sorted by key). A worker that dies loses its
batch, which runs again: the local pool is rebuilt and the unfinished batches resubmitted;
Dask reschedules a lost worker's task itself and retries a failed one (`retries`).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from multiprocessing import get_context
from typing import Any, Protocol

from schemas.errors import MrcError
from services.sweep.batch import BatchResult, run_batch
from services.sweep.plan import Batch

log = logging.getLogger(__name__)
PRE_SPAWN_ENV = "distributed.nanny.pre-spawn-environ"
TRIM = "MALLOC_TRIM_THRESHOLD_"
OnDone = Callable[[BatchResult], None]
RETRIES = 2


class SweepError(MrcError):
    """A sweep that could not be run to its end."""


class Executor(Protocol):
    name: str
    restarts: int  # batches run again after their worker died

    def run(self, batches: Sequence[Batch], on_done: OnDone) -> None: ...


@dataclass
class Serial:
    """Every batch in this process, one after the other (the single-process baseline)."""

    name: str = "single process"
    restarts: int = 0

    def run(self, batches: Sequence[Batch], on_done: OnDone) -> None:
        for b in batches:
            on_done(run_batch(b))


@dataclass
class LocalPool:
    """Worker processes (spawned: no state forked from the parent) over this machine's
    cores; `retries` rebuilds of a broken pool before the sweep gives up."""

    workers: int = field(default_factory=lambda: os.cpu_count() or 1)
    retries: int = RETRIES
    name: str = "local processes"
    restarts: int = 0

    def run(self, batches: Sequence[Batch], on_done: OnDone) -> None:
        todo = {b.index: b for b in batches}
        broken = 0
        while todo:
            try:
                self._round(todo, on_done)
            except BrokenProcessPool as exc:
                broken += 1
                if broken > self.retries:
                    raise SweepError(
                        f"local workers died {broken} times; {len(todo)} batches unfinished "
                        f"(first: {min(todo)}): {exc}"
                    ) from exc
                self.restarts += len(todo)

    def _round(self, todo: dict[int, Batch], on_done: OnDone) -> None:
        """Run what is left of `todo` in one pool, removing each batch as it finishes."""
        n = max(1, min(self.workers, len(todo)))
        pool = ProcessPoolExecutor(max_workers=n, mp_context=get_context("spawn"))
        try:
            pending: dict[Future[BatchResult], int] = {
                pool.submit(run_batch, b): i for i, b in todo.items()
            }
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    i = pending.pop(fut)
                    result = fut.result()  # BrokenProcessPool: the caller starts again
                    del todo[i]
                    on_done(result)
        except BaseException:
            # Interrupted or failed: drop the queued batches rather than wait for them all.
            for proc in list(getattr(pool, "_processes", {}).values()):
                proc.terminate()
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        pool.shutdown(wait=True)


@dataclass
class DaskExecutor:
    """Batches as Dask tasks. `address`: `tcp://HOST:8786` joins a running scheduler (its
    workers need mrc installed and, for `--logs`, the log folder); `local:N` starts a
    LocalCluster of N single-threaded worker processes for the run."""

    address: str
    retries: int = RETRIES
    name: str = "dask"
    restarts: int = 0

    def run(self, batches: Sequence[Batch], on_done: OnDone) -> None:
        from distributed import Client, as_completed

        cluster: Any = None
        if self.address.startswith("local:"):
            n = parse_local(self.address)
            cluster = local_cluster(n)
            client = Client(cluster)
        else:
            try:
                client = Client(self.address, timeout=30)
            except OSError as exc:
                raise SweepError(
                    f"--dask {self.address}: cannot reach the scheduler: {exc}"
                ) from exc
            warn_trim(client, self.address)
        try:
            futures = [
                client.submit(run_batch, b, retries=self.retries, pure=False) for b in batches
            ]
            for fut in as_completed(futures):
                try:
                    result: BatchResult = fut.result()
                except Exception as exc:  # a task's error after its retries, whatever it was
                    raise SweepError(f"dask task {fut.key} failed: {exc}") from exc
                on_done(result)
            self.restarts += _reruns(client, futures, self.retries)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()


def local_cluster(n: int) -> Any:
    """A LocalCluster of n single-threaded worker processes, started without Dask's
    MALLOC_TRIM_THRESHOLD_=65536: it fixes glibc's thresholds, so every numpy array over
    128 KiB is mmap'd and unmapped anew, and a batch of 40 robots took 1.7-2.3x the CPU
    (much of it in the kernel). Without it a worker steps a batch as fast as this process."""
    import dask
    from distributed import LocalCluster

    with dask.config.set({f"{PRE_SPAWN_ENV}.{TRIM}": None}):
        return LocalCluster(
            n_workers=n, threads_per_worker=1, processes=True,
            dashboard_address=None, silence_logs=logging.WARNING,
        )  # fmt: skip


def _worker_trim() -> str | None:
    return os.environ.get(TRIM)


def warn_trim(client: Any, address: str) -> list[str]:
    """Warn about workers started with MALLOC_TRIM_THRESHOLD_ (Dask's default): they step a
    batch at about half speed. The workers' addresses that have it."""
    try:
        got: dict[str, str | None] = client.run(_worker_trim)
    except Exception as exc:  # a diagnostic only
        log.debug("dask: could not ask the workers for %s: %s", TRIM, exc)
        return []
    slow = sorted(w for w, v in got.items() if v is not None)
    if slow:
        log.warning(
            "dask %s: %d of %d workers run with %s=%s, which doubles a sweep's CPU (every "
            "numpy array over 128 KiB mmap'd anew); start them with "
            "distributed.nanny.pre-spawn-environ.%s: null in their dask config "
            "(docs/sweep.md)",
            address, len(slow), len(got), TRIM, got[slow[0]], TRIM,
        )  # fmt: skip
    return slow


def _reruns(client: Any, futures: Sequence[Any], retries: int) -> int:
    """Tasks the scheduler ran again: on a worker that died under them (`suspicious`) or
    after an error (`retries` used). Asked while the futures still hold the tasks; 0 when
    the scheduler does not say (another distributed version)."""
    try:
        counted: int = client.run_on_scheduler(
            _scheduler_reruns, keys=[f.key for f in futures], retries=retries
        )
    except Exception as exc:  # a diagnostic: the rows are complete either way
        log.warning("dask: could not count the rerun tasks: %s", exc)
        return 0
    return counted


def _scheduler_reruns(dask_scheduler: Any, keys: Sequence[Any], retries: int) -> int:
    total = 0
    for k in keys:
        ts = dask_scheduler.tasks.get(k)
        if ts is None:
            continue
        total += int(getattr(ts, "suspicious", 0))
        total += max(0, retries - int(getattr(ts, "retries", retries)))
    return total


def parse_local(address: str) -> int:
    """N of `local:N` (at least 1)."""
    text = address.removeprefix("local:")
    if not text.isdigit() or int(text) < 1:
        raise SweepError(f"--dask {address}: use local:N with N >= 1 workers, or tcp://HOST:PORT")
    return int(text)


def executor(workers: int | None = None, dask: str | None = None) -> Executor:
    """The executor the options ask for: Dask if given, else local processes."""
    if dask:
        if dask.startswith("local:"):
            parse_local(dask)
        elif not dask.startswith(("tcp://", "tls://", "ws://", "wss://", "inproc://")):
            raise SweepError(f"--dask {dask}: use tcp://HOST:PORT or local:N")
        return DaskExecutor(dask)
    if workers is not None and workers < 1:
        raise SweepError(f"--workers {workers}: give at least 1")
    if workers == 1:
        return Serial()
    return LocalPool(workers) if workers else LocalPool()
