"""Runners that execute a job's pending runs: a local process pool or Ray tasks, with resume and retry.

Both backends run `crwm.collect.worker.execute`, which writes each run's files itself, so a run
that finished is on disk whatever happens to the driver. A run whose worker dies (kill -9, out
of memory) or whose code raised is recorded as a failed attempt and tried once more.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from crwm.collect.interventions import Intervention
from crwm.collect.manifest import Job, RunRecord, read_records, run_paths, write_record
from crwm.errors import InputError

MAX_ATTEMPTS = 2  # a failed run is retried once per invocation


@dataclass
class Task:
    """A run handed to a backend: the intervention and the arguments of `execute`."""

    intervention: Intervention
    attempt: int
    errors: list[str]

    def args(self, job: Job, out: Path, tensorboard: bool) -> tuple[Any, ...]:
        iv = self.intervention
        return (
            iv.to_dict(),
            job.steps[iv.task],
            job.eval_episodes[iv.task],
            job.ppo_overrides,
            str(out),
            self.attempt,
            self.errors,
            tensorboard,
        )


class PoolBackend:
    """A local pool of spawned worker processes; a dead worker breaks the pool, which is rebuilt."""

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._pool = self._new()
        self._futures: dict[Future, Task] = {}

    def _new(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(max_workers=self.workers, mp_context=get_context("spawn"))

    def submit(self, task: Task, args: tuple[Any, ...]) -> None:
        from crwm.collect.worker import execute

        self._futures[self._pool.submit(execute, *args)] = task

    def wait_any(self) -> Iterator[tuple[Task, dict[str, Any] | None, str | None]]:
        done, _ = wait(list(self._futures), return_when=FIRST_COMPLETED)
        broken = False
        for f in done:
            task = self._futures.pop(f)
            try:
                yield task, f.result(), None
            except BrokenProcessPool:
                broken = True
                yield task, None, "worker process died (killed or out of memory)"
            except Exception as e:  # raised outside the run's own try, e.g. unpicklable arguments
                yield task, None, f"{type(e).__name__}: {e}"
        if broken:
            # Every future of a broken pool fails; their runs were in flight and count as one attempt.
            for f, task in list(self._futures.items()):
                self._futures.pop(f)
                yield task, None, "worker process died (killed or out of memory)"
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = self._new()

    def in_flight(self) -> int:
        return len(self._futures)

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


class RayBackend:
    """Ray tasks (one CPU each) on a running cluster (`address`) or a local instance started here.

    Workers write their run files straight into the collection directory, so on a multi-node
    cluster that directory must be on a filesystem every node mounts, and crwm[sim] must be
    installed on every node.
    """

    def __init__(self, workers: int, address: str | None) -> None:
        try:
            import ray
        except ImportError:
            raise InputError("the Ray backend needs ray; install it with `pip install 'crwm[ray]'`.") from None
        self.ray = ray
        if not ray.is_initialized():
            if address:
                ray.init(address=address, include_dashboard=False, log_to_driver=False)
            else:
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        from crwm.collect.worker import execute

        self._remote = ray.remote(num_cpus=1, max_retries=0)(execute)
        self._refs: dict[Any, Task] = {}

    def submit(self, task: Task, args: tuple[Any, ...]) -> None:
        self._refs[self._remote.remote(*args)] = task

    def wait_any(self) -> Iterator[tuple[Task, dict[str, Any] | None, str | None]]:
        ready, _ = self.ray.wait(list(self._refs), num_returns=1)
        for ref in ready:
            task = self._refs.pop(ref)
            try:
                yield task, self.ray.get(ref), None
            except self.ray.exceptions.RayError as e:
                yield task, None, f"ray task failed: {type(e).__name__}: {str(e).splitlines()[0]}"

    def in_flight(self) -> int:
        return len(self._refs)

    def close(self) -> None:
        """Leave the Ray instance running: it may be the caller's, and it is cheap to reuse."""


@dataclass
class JobReport:
    done: list[RunRecord] = field(default_factory=list)
    failed: list[RunRecord] = field(default_factory=list)
    skipped: int = 0
    wall_seconds: float = 0.0

    @property
    def train_steps(self) -> int:
        return sum(r.train_steps for r in self.done)


def interleaved(interventions: list[Intervention]) -> list[Intervention]:
    """Config-major order (config 0 of every task, then config 1, ...): a partial job covers every task."""
    index: dict[str, int] = {}
    keyed: list[tuple[int, int, Intervention]] = []
    for iv in interventions:
        keyed.append((index.get(iv.task, 0), len(keyed), iv))
        index[iv.task] = index.get(iv.task, 0) + 1
    return [iv for _, _, iv in sorted(keyed, key=lambda k: (k[0], k[1]))]


def pending_tasks(out: Path, interventions: list[Intervention]) -> tuple[list[Task], int]:
    """Runs without a done record, interleaved over tasks; a killed run's stale marker counts as one attempt."""
    records = read_records(out)
    tasks: list[Task] = []
    skipped = 0
    for iv in interleaved(interventions):
        rec = records.get(iv.run_id)
        if rec is not None and rec.status == "done":
            skipped += 1
            continue
        errors = list(rec.errors) if rec is not None else []
        marker = run_paths(out, iv.run_id)[2]
        if marker.exists():
            errors.append("interrupted: the job stopped while this run was in flight")
            marker.unlink()
        tasks.append(Task(iv, attempt=1, errors=errors))
    return tasks, skipped


Callback = Callable[[RunRecord, JobReport], None]


def run_pending(
    out: Path,
    job: Job,
    interventions: list[Intervention],
    backend: PoolBackend | RayBackend,
    workers: int,
    tensorboard: bool = False,
    on_record: Callback | None = None,
) -> JobReport:
    """Execute every pending run with at most `workers` in flight; retry each failure once."""
    start = time.perf_counter()
    queue, skipped = pending_tasks(out, interventions)
    report = JobReport(skipped=skipped)
    try:
        while queue or backend.in_flight():
            while queue and backend.in_flight() < workers:
                task = queue.pop(0)
                backend.submit(task, task.args(job, out, tensorboard))
            for task, result, crash in backend.wait_any():
                if result is not None:
                    record = RunRecord.model_validate(result)
                else:
                    iv = task.intervention
                    record = RunRecord(
                        run_id=iv.run_id,
                        task=iv.task,
                        status="failed",
                        attempts=task.attempt,
                        errors=[*task.errors, f"attempt {task.attempt}: {crash}"],
                    )
                    write_record(out, record)
                    run_paths(out, iv.run_id)[2].unlink(missing_ok=True)
                if record.status == "failed" and task.attempt < MAX_ATTEMPTS:
                    queue.append(Task(task.intervention, task.attempt + 1, record.errors))
                    continue
                (report.done if record.status == "done" else report.failed).append(record)
                report.wall_seconds = time.perf_counter() - start
                if on_record is not None:
                    on_record(record, report)
    finally:
        backend.close()
    report.wall_seconds = time.perf_counter() - start
    return report
