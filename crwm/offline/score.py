"""Score recorded trajectories with reward code in the sandbox: R̄(τ) = mean reward over the steps of τ.

Steps are scored in large batches that mix many trajectories (one sandbox call per batch) and reduced
into per-trajectory sums, so memory stays bounded by the batch whatever the number of trajectories.
"""

from __future__ import annotations

import ast
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from crwm.errors import InputError
from crwm.task import REWARD_FUNCTION
from crwm.trajectories.source import (
    DEFAULT_BATCH_STEPS,
    StepBatch,
    TrajectoryKeys,
    iter_step_batches,
    observation_names,
    open_step_file,
)

Progress = Callable[[int], None]


def reward_inputs(code: str) -> list[str] | None:
    """The observation names `compute_reward` takes, or None when it takes one `obs` dict (all of them)."""
    try:
        tree = ast.parse(code)
    except SyntaxError as e:
        raise InputError(f"reward code does not parse: {e.msg} at line {e.lineno}; fix the syntax.") from None
    for node in tree.body:
        if isinstance(node, ast.FunctionDef) and node.name == REWARD_FUNCTION:
            a = node.args
            names = [p.arg for p in (*a.posonlyargs, *a.args, *a.kwonlyargs)]
            return None if names == ["obs"] else names
    raise InputError(f"reward code defines no top-level `{REWARD_FUNCTION}`; define it (see crwm.task).")


def _run_reward(code: str, observations: dict[str, np.ndarray],
                timeout_s: float) -> tuple[np.ndarray, dict[str, np.ndarray], list[str]]:
    # Imported here so the AUC math and converters work without the sandbox's worker being started.
    from crwm.sandbox import run_reward

    out = run_reward(code, observations, timeout_s=timeout_s)
    return out.total, out.components, list(out.warnings)


def _prefetched(batches: Iterator[StepBatch]) -> Iterator[StepBatch]:
    """Read the next batch in a thread while the sandbox scores this one (Arrow releases the GIL)."""
    with ThreadPoolExecutor(max_workers=1) as pool:
        pending = pool.submit(next, batches, None)
        while (batch := pending.result()) is not None:
            pending = pool.submit(next, batches, None)
            yield batch


class _Sums:
    """Per-trajectory running sums that grow as new trajectories appear."""

    def __init__(self) -> None:
        self.values = np.zeros(0)
        self.bad = np.zeros(0, dtype=np.int64)

    def add(self, trajectory: np.ndarray, x: np.ndarray, n: int) -> None:
        if self.values.size < n:
            self.values = np.r_[self.values, np.zeros(n - self.values.size)]
            self.bad = np.r_[self.bad, np.zeros(n - self.bad.size, dtype=np.int64)]
        finite = np.isfinite(x)
        self.values += np.bincount(trajectory, weights=np.where(finite, x, 0.0), minlength=n)[:n]
        if not finite.all():
            self.bad += np.bincount(trajectory[~finite], minlength=n)[:n]


@dataclass
class TrajectoryScores:
    """Per-trajectory results: R̄ (mean_reward), each component's mean, success, length, non-finite counts."""

    keys: TrajectoryKeys
    mean_reward: np.ndarray
    success: np.ndarray
    n_steps: np.ndarray
    nonfinite: np.ndarray
    components: dict[str, np.ndarray] = field(default_factory=dict)
    component_nonfinite: dict[str, np.ndarray] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)


def _as_steps(name: str, x: object, n: int) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.shape == (n, 1):
        a = a[:, 0]
    if a.shape != (n,):
        raise InputError(
            f"the reward's {name} has shape {a.shape} for a batch of {n} steps; return one value per step "
            f"(shape ({n},))."
        )
    return a


def score_trajectories(
    code: str,
    files: Sequence[Path],
    success_key: str | None = None,
    task: str | None = None,
    observations: Sequence[str] | None = None,
    batch_steps: int = DEFAULT_BATCH_STEPS,
    timeout_s: float = 10.0,
    progress: Progress | None = None,
) -> TrajectoryScores:
    """Stream `files`, score every step with `code` in the sandbox and reduce to per-trajectory means.

    `observations` are the columns handed to the reward (default: what `compute_reward` asks for;
    all recorded observations when it takes an `obs` dict). Success of a trajectory is the success
    column at its last step (largest t).
    """
    keys = TrajectoryKeys()
    names = list(observations) if observations is not None else reward_inputs(code)
    if names is None:
        names = observation_names(open_step_file(files[0]).schema_arrow)
    total = _Sums()
    comps: dict[str, _Sums] = {}
    count = np.zeros(0, dtype=np.int64)
    last_t = np.zeros(0, dtype=np.int64)
    last_success = np.zeros(0, dtype=bool)
    sandbox_warnings: dict[str, None] = {}
    batches = iter_step_batches(files, keys, names, success_key=success_key, task=task, batch_steps=batch_steps)
    for batch in _prefetched(batches):
        n_rows, n = len(batch), len(keys)
        r, c, said = _run_reward(code, batch.observations, timeout_s)
        sandbox_warnings.update(dict.fromkeys(said))
        total.add(batch.trajectory, _as_steps("total", r, n_rows), n)
        if comps and set(c) != set(comps):
            raise InputError(
                f"the reward returned components {sorted(c)} on one batch and {sorted(comps)} on another; "
                "return the same component names on every call."
            )
        for name, v in c.items():
            comps.setdefault(name, _Sums()).add(batch.trajectory, _as_steps(f"component {name!r}", v, n_rows), n)
        if count.size < n:
            grow = n - count.size
            count = np.r_[count, np.zeros(grow, dtype=np.int64)]
            last_t = np.r_[last_t, np.full(grow, -1, dtype=np.int64)]
            last_success = np.r_[last_success, np.zeros(grow, dtype=bool)]
        count += np.bincount(batch.trajectory, minlength=n)[:n]
        # The row with the largest t of each trajectory in this batch; keep it if later than any before.
        order = np.lexsort((batch.t, batch.trajectory))
        tr = batch.trajectory[order]
        ends = np.r_[np.flatnonzero(tr[1:] != tr[:-1]), tr.size - 1]
        gid, tt, ss = tr[ends], batch.t[order][ends], batch.success[order][ends]
        later = tt > last_t[gid]
        last_t[gid[later]], last_success[gid[later]] = tt[later], ss[later]
        if progress is not None:
            progress(n_rows)
    if len(keys) == 0:
        raise InputError(
            "no steps were read" + (f" for task {task!r}" if task else "") + "; check the path and the task id."
        )
    steps = np.maximum(count, 1)
    return TrajectoryScores(
        keys=keys,
        mean_reward=total.values / steps,
        success=last_success,
        n_steps=count,
        nonfinite=total.bad,
        components={k: s.values / steps for k, s in comps.items()},
        component_nonfinite={k: s.bad for k, s in comps.items()},
        warnings=[f"sandbox: {w}" for w in sandbox_warnings],
    )
