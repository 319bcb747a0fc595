"""A collection job from start to dataset: sample interventions, run them resumably, assemble the tables."""

from __future__ import annotations

import fcntl
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from crwm.collect.assemble import Assembled, assemble
from crwm.collect.interventions import Intervention, sample_interventions
from crwm.collect.manifest import (
    Job,
    RunRecord,
    create_or_check,
    manifest_interventions,
    read_manifest,
    read_records,
)
from crwm.collect.runners import JobReport, PoolBackend, RayBackend, run_pending
from crwm.envs import adapter_ids
from crwm.errors import InputError
from crwm.rl.config import load_task_config


def make_job(
    tasks: Sequence[str],
    n_configs: int,
    seed: int = 0,
    steps: int | None = None,
    eval_episodes: int | None = None,
    w_low: float = 0.0,
    w_high: float = 1.0,
    ppo_overrides: dict[str, Any] | None = None,
) -> Job:
    """Resolve per-task defaults (steps, evaluation episodes) from the task configs."""
    unknown = [t for t in tasks if t not in adapter_ids()]
    if unknown:
        raise InputError(f"no adapter for tasks {unknown}; choose from {', '.join(adapter_ids())}.")
    if steps is not None and steps <= 0:
        raise InputError(f"--steps {steps}: give a positive number of PPO training steps per run.")
    if eval_episodes is not None and eval_episodes <= 0:
        raise InputError(f"--eval-episodes {eval_episodes}: give at least 1 evaluation episode.")
    configs = {t: load_task_config(t) for t in tasks}
    return Job(
        tasks=list(tasks),
        n_configs=n_configs,
        seed=seed,
        w_low=w_low,
        w_high=w_high,
        steps={t: steps or c.steps for t, c in configs.items()},
        eval_episodes={t: eval_episodes or c.eval_episodes for t, c in configs.items()},
        ppo_overrides=dict(ppo_overrides or {}),
    )


class _Progress:
    """Runs done, PPO steps/s over this invocation, ETA; one line per finished run."""

    def __init__(self, total: int, skipped: int, console: Console) -> None:
        self.console = console
        self.bar = Progress(
            TextColumn("[bold]collect"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[rate]}"),
            TimeElapsedColumn(),
            TextColumn("eta"),
            TimeRemainingColumn(),
            console=console,
            disable=not console.is_terminal,
        )
        self.task = self.bar.add_task("runs", total=total, completed=skipped, rate="")
        self.total, self.skipped = total, skipped

    def __call__(self, record: RunRecord, report: JobReport) -> None:
        rate = report.train_steps / max(report.wall_seconds, 1e-9)
        finished = self.skipped + len(report.done) + len(report.failed)
        left = self.total - finished
        eta = left * report.wall_seconds / max(finished - self.skipped, 1)
        self.bar.update(self.task, completed=finished, rate=f"{rate:,.0f} steps/s")
        status = f"fitness {record.fitness:.3f}" if record.status == "done" else f"FAILED {record.errors[-1]}"
        self.console.print(
            f"[{finished}/{self.total}] {record.run_id}: {status} "
            f"({record.train_steps} steps, {record.train_seconds:.1f}s train) "
            f"| {rate:,.0f} steps/s, eta {eta:.0f}s",
            highlight=False,
        )


def collect(
    out: str | Path,
    job: Job,
    backend: str = "pool",
    workers: int = 2,
    address: str | None = None,
    tensorboard: bool = False,
    console: Console | None = None,
) -> tuple[JobReport, Assembled | None]:
    """Run (or resume) the collection in `out` and assemble its dataset from the done runs."""
    if workers <= 0:
        raise InputError(f"--workers {workers}: give at least 1 worker.")
    if backend not in ("pool", "ray"):
        raise InputError(f"unknown backend {backend!r}; choose pool or ray.")
    out = Path(out)
    console = console or Console(stderr=True)
    interventions = sample_interventions(job.tasks, job.n_configs, job.seed, job.w_low, job.w_high)
    out.mkdir(parents=True, exist_ok=True)
    with _exclusive(out):
        create_or_check(out, job, interventions, " ".join(sys.argv))
        interventions = manifest_interventions(read_manifest(out))
        runner = PoolBackend(workers) if backend == "pool" else RayBackend(workers, address)
        progress = _Progress(len(interventions), _done_count(out, interventions), console)
        with progress.bar:
            report = run_pending(out, job, interventions, runner, workers, tensorboard, on_record=progress)
        assembled = assemble(out, interventions) if report.done or report.skipped else None
    return report, assembled


@contextmanager
def _exclusive(out: Path) -> Iterator[None]:
    """Hold `out/.lock` so two drivers never work one directory; the OS drops it if the driver is killed."""
    with open(out / ".lock", "w") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise InputError(
                f"another `crwm collect run` is working in {str(out)!r}; wait for it, or stop it and rerun."
            ) from None
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _done_count(out: Path, interventions: list[Intervention]) -> int:
    records = read_records(out)
    return sum(1 for iv in interventions if iv.run_id in records and records[iv.run_id].status == "done")
