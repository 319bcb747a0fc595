"""The `evaluate_offline_auc` tool: how well a reward tells recorded successes from failures, without RL."""

from __future__ import annotations

import os
import time
from collections.abc import Sequence

from crwm.errors import InputError
from crwm.offline.report import OfflineAUCReport, alignment_report
from crwm.offline.score import Progress, score_trajectories
from crwm.trajectories.paths import output_path, step_table_files
from crwm.trajectories.source import DEFAULT_BATCH_STEPS, tasks_by_file

__all__ = ["OfflineAUCReport", "evaluate_offline_auc"]


def evaluate_offline_auc(
    code: str,
    trajectories: str | os.PathLike[str],
    success_key: str | None = None,
    task: str | None = None,
    allowed_roots: Sequence[str | os.PathLike[str]] | None = None,
    n_bootstrap: int = 1000,
    confidence: float = 0.95,
    seed: int = 0,
    plot: str | os.PathLike[str] | None = None,
    include_trajectories: bool = True,
    batch_steps: int = DEFAULT_BATCH_STEPS,
    timeout_s: float = 10.0,
    progress: Progress | None = None,
) -> OfflineAUCReport:
    """Score every step of the recorded trajectories with `code` (in the sandbox) and report the AUC of R̄(τ).

    code: reward source defining `compute_reward` (the crwm reward contract).
    trajectories: a step-table Parquet file or a directory of them, resolved inside `allowed_roots`
        (default: the packaged real trajectories, then the current directory); e.g. "FetchPush-v4.parquet".
    success_key: the column holding per-step success (default `success`); a trajectory's success is its
        value at the last step.
    task: which task's trajectories to use when the files hold several.
    n_bootstrap, confidence, seed: the per-class bootstrap interval of the AUC.
    plot: where to write the ROC + histogram PNG (none when omitted); it must lie inside an allowed root.
    include_trajectories: list R̄ of every trajectory in the report.
    batch_steps: steps per sandbox call; bounds memory while streaming.
    """
    start = time.perf_counter()
    if not isinstance(code, str) or not code.strip():
        raise InputError("code is empty; pass the source of a reward that defines compute_reward.")
    files = step_table_files(trajectories, allowed_roots)
    plot_path = output_path(plot, allowed_roots) if plot is not None else None
    by_file = tasks_by_file(files)
    tasks = sorted({t for ts in by_file.values() for t in ts})
    if task is None and len(tasks) > 1:
        raise InputError(
            f"{str(trajectories)!r} holds trajectories of {len(tasks)} tasks ({', '.join(tasks)}); "
            "a reward is written for one task, so pass task=<one of them>."
        )
    if task is not None and task not in tasks:
        raise InputError(f"no trajectories of task {task!r} in {str(trajectories)!r}; it holds {', '.join(tasks)}.")
    if task is not None:
        files = [f for f in files if task in by_file[f]]
    scores = score_trajectories(code, files, success_key=success_key, task=task, batch_steps=batch_steps,
                                timeout_s=timeout_s, progress=progress)
    scored = time.perf_counter()
    report = alignment_report(
        scores, n_bootstrap=n_bootstrap, confidence=confidence, seed=seed,
        plot=plot_path, task=task or (tasks[0] if tasks else None),
        success_key=success_key, sources=[str(f) for f in files], include_trajectories=include_trajectories,
    )
    report.timings_s.update(score=scored - start, total=time.perf_counter() - start)
    return report
