"""From per-trajectory R̄ to the alignment report: AUC, bootstrap CI, component AUCs, refusals, warnings."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from pydantic import BaseModel, Field

from crwm.errors import InputError
from crwm.offline.auc import bootstrap_aucs, rank_auc, roc_curve
from crwm.offline.plot import plot_alignment
from crwm.offline.score import TrajectoryScores

MIN_PER_CLASS = 5
NAMED_AT_MOST = 10


class ComponentAUC(BaseModel):
    """How well one returned reward term, averaged over each trajectory, separates success from failure."""

    name: str
    auc: float | None = Field(description="AUC of the term's per-trajectory mean; None when it is not finite.")
    ci_low: float | None = None
    ci_high: float | None = None
    mean_success: float | None = None
    mean_failure: float | None = None
    note: str | None = None


class TrajectoryScore(BaseModel):
    trajectory: str = Field(description="task/run_id/ep<episode>")
    task: str
    run_id: str
    episode: int
    success: bool
    mean_reward: float = Field(description="R̄(τ), the reward averaged over the trajectory's steps")
    n_steps: int


class OfflineAUCReport(BaseModel):
    """Offline alignment of a reward: AUC of R̄(τ) between successful and failed trajectories."""

    auc: float = Field(description="P(R̄_success > R̄_fail) + ½·P(tie) over all success × failure pairs")
    ci_low: float
    ci_high: float
    confidence: float
    n_bootstrap: int
    seed: int
    n_trajectories: int
    n_success: int
    n_failure: int
    n_pairs: int
    n_steps: int
    task: str | None
    success_key: str
    mean_reward_success: float
    mean_reward_failure: float
    components: list[ComponentAUC]
    trajectories: list[TrajectoryScore]
    sources: list[str]
    plot: str | None = None
    warnings: list[str] = Field(default_factory=list)
    timings_s: dict[str, float] = Field(default_factory=dict)


def _named(scores: TrajectoryScores, idx: np.ndarray, counts: np.ndarray) -> str:
    shown = ", ".join(f"{scores.keys.name(int(i))} ({int(counts[i])} steps)" for i in idx[:NAMED_AT_MOST])
    more = f" and {idx.size - NAMED_AT_MOST} more" if idx.size > NAMED_AT_MOST else ""
    return shown + more


def alignment_report(
    scores: TrajectoryScores,
    n_bootstrap: int = 1000,
    confidence: float = 0.95,
    seed: int = 0,
    plot: str | Path | None = None,
    task: str | None = None,
    success_key: str | None = None,
    sources: list[str] | None = None,
    include_trajectories: bool = True,
) -> OfflineAUCReport:
    """Refuse what would mislead, then measure. Raises InputError for non-finite rewards or a missing class."""
    warnings: list[str] = list(scores.warnings)
    bad = np.flatnonzero(scores.nonfinite)
    if bad.size:
        raise InputError(
            f"the reward is NaN or inf on {bad.size} trajectories: {_named(scores, bad, scores.nonfinite)}; "
            "guard divisions, logs and square roots in compute_reward."
        )
    y = scores.success
    n1, n0 = int(y.sum()), int((~y).sum())
    if n1 == 0 or n0 == 0:
        which = "successes" if n0 == 0 else "failures"
        raise InputError(
            f"all {y.size} trajectories are {which}, so success cannot be told from failure and the AUC is "
            f"undefined (it is not 1.0); add {'failed' if n0 == 0 else 'successful'} trajectories or check "
            f"success_key ({success_key or 'success'!r}, read at each trajectory's last step)."
        )
    if min(n1, n0) < MIN_PER_CLASS:
        warnings.append(
            f"only {n1} successes and {n0} failures: with fewer than {MIN_PER_CLASS} per class the AUC "
            "moves in large steps and its interval is wide; record more trajectories."
        )
    r = scores.mean_reward
    t0 = time.perf_counter()
    auc = rank_auc(r, y)
    t1 = time.perf_counter()
    if np.ptp(r) == 0.0:
        warnings.append(
            f"R̄ is the same ({r[0]:.6g}) for every trajectory, so the AUC is 0.5 by ties: the reward does "
            "not distinguish these trajectories at all."
        )
    finite, notes = {}, {}
    for name, values in scores.components.items():
        nonfinite = np.flatnonzero(scores.component_nonfinite[name])
        if nonfinite.size:
            notes[name] = f"NaN or inf on {_named(scores, nonfinite, scores.component_nonfinite[name])}"
            warnings.append(f"component {name!r}: {notes[name]}.")
        else:
            finite[name] = values
            if np.ptp(values) == 0.0:
                notes[name] = "constant over all trajectories (AUC 0.5 by ties)"
    # One set of resamples for R̄ and every component, so their intervals are comparable.
    cis = bootstrap_aucs([r, *finite.values()], y, n_resamples=n_bootstrap, confidence=confidence, seed=seed)
    ci, component_cis = cis[0], dict(zip(finite, cis[1:], strict=True))
    t2 = time.perf_counter()
    components = []
    for name in scores.components:
        if name not in finite:
            components.append(ComponentAUC(name=name, auc=None, note=notes[name]))
            continue
        values, c_ci = finite[name], component_cis[name]
        components.append(ComponentAUC(
            name=name, auc=rank_auc(values, y), ci_low=c_ci.low, ci_high=c_ci.high,
            mean_success=float(values[y].mean()), mean_failure=float(values[~y].mean()), note=notes.get(name),
        ))
    t3 = time.perf_counter()
    plot_path = None
    if plot is not None:
        fpr, tpr = roc_curve(r, y)
        title = f"{task or ', '.join(sorted(set(scores.keys.task)))}: AUC {auc:.3f} [{ci.low:.3f}, {ci.high:.3f}]"
        plot_path = str(plot_alignment(fpr, tpr, auc, r[y], r[~y], plot, title=title))
    trajectories = []
    if include_trajectories:
        k = scores.keys
        # Listed by (task, run_id, episode), whatever order the files or batches met them in.
        order = sorted(range(len(k)), key=lambda i: (k.task[i], k.run_id[i], k.episode[i]))
        trajectories = [
            TrajectoryScore(trajectory=k.name(i), task=k.task[i], run_id=k.run_id[i], episode=k.episode[i],
                            success=bool(y[i]), mean_reward=float(r[i]), n_steps=int(scores.n_steps[i]))
            for i in order
        ]
    return OfflineAUCReport(
        auc=auc, ci_low=ci.low, ci_high=ci.high, confidence=confidence, n_bootstrap=n_bootstrap, seed=seed,
        n_trajectories=int(y.size), n_success=n1, n_failure=n0, n_pairs=n1 * n0,
        n_steps=int(scores.n_steps.sum()), task=task, success_key=success_key or "success",
        mean_reward_success=float(r[y].mean()), mean_reward_failure=float(r[~y].mean()),
        components=components, trajectories=trajectories, sources=sources or [], plot=plot_path,
        warnings=warnings,
        timings_s={"auc": t1 - t0, "bootstrap": t2 - t1, "components": t3 - t2},
    )
