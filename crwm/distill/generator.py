"""Ground-truth generator: lagged causal dynamics with transient edges, a score sink, tasks and a macro table.

The process is the one the distillation assumes,
    s_t = (M_inv ⊙ (1 + M_trans(s_{t-1}))) s_{t-1} + diag · s_{t-1} + noise,
with a DAG skeleton `M_inv` (convention `M[i, j] != 0`: j -> i), per-variable persistence `diag`, and
transient edges whose multiplier depends on the state of a third variable:
    flip  1 + M_trans = sign(s_k)          the edge's sign flips with s_k, cancelling on average
    gate  1 + M_trans = a · 1[s_k > q]     the edge acts only in rare "contact" states (about 10 %)
    none  1 + M_trans = 1                  a static control
The last variable is `score`, a sink fed by some variables; those with a directed path to it are valid,
the rest spurious. Several tasks each see a subset of the variables (the others are held at zero and
marked absent). The macro table mimics RL runs: a run's weights shift the mean of the weighted variables
and its fitness is the run's mean score, so a prior provider can be benchmarked on it too.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import pyarrow as pa

from crwm.dataset import make_macro_table, make_step_table, write_table
from crwm.errors import InputError

Regime = Literal["flip", "gate", "none"]
REGIMES: tuple[str, ...] = ("flip", "gate", "none")
GATE_QUANTILE = 1.2816  # standard-normal 90 % quantile: a gate is open about 10 % of the time
GATE_GAIN = 3.0
SCORE = "score"


@dataclass
class GroundTruth:
    """A known lagged causal system over `variables` (the last one is `score`).

    M_inv: (n, n) skeleton weights; diag: (n,) persistence; transient: (n, n) bool, edges with a
    state-dependent multiplier; gate_on: (n, n) int, the variable k that drives edge (i, j), -1 if static.
    """

    variables: list[str]
    M_inv: np.ndarray
    diag: np.ndarray
    transient: np.ndarray
    gate_on: np.ndarray
    regime: str
    noise: float = 0.1
    tasks: dict[str, list[str]] = field(default_factory=dict)
    # Each variable's spread: gates open above GATE_QUANTILE spreads (set by `generate` for the gate regime).
    spread: np.ndarray | None = None

    @property
    def n(self) -> int:
        return len(self.variables)

    @property
    def edges(self) -> np.ndarray:
        return self.M_inv != 0

    @property
    def valid(self) -> list[str]:
        """Variables with a directed path to score."""
        reach = _ancestors(self.edges, self.n - 1)
        return [v for i, v in enumerate(self.variables[:-1]) if reach[i]]

    @property
    def spurious(self) -> list[str]:
        valid = set(self.valid)
        return [v for v in self.variables[:-1] if v not in valid]

    @property
    def _spread(self) -> np.ndarray:
        return np.ones(self.n) if self.spread is None else self.spread

    def multiplier(self, S: np.ndarray) -> np.ndarray:
        """1 + M_trans(s) for a batch of states S (b, n): shape (b, n, n); 1 for static edges."""
        b = S.shape[0]
        out = np.ones((b, self.n, self.n))
        rows, cols = np.nonzero(self.transient)
        if rows.size == 0 or self.regime == "none":
            return out
        drive = S[:, self.gate_on[rows, cols]]  # (b, n_transient)
        if self.regime == "flip":
            out[:, rows, cols] = np.where(drive > 0, 1.0, -1.0)
        else:
            out[:, rows, cols] = GATE_GAIN * (drive > GATE_QUANTILE * self._spread[self.gate_on[rows, cols]])
        return out


def _ancestors(edges: np.ndarray, target: int) -> np.ndarray:
    reach = np.zeros(edges.shape[0], bool)
    frontier = [target]
    while frontier:
        i = frontier.pop()
        for j in np.flatnonzero(edges[i]):
            if not reach[j]:
                reach[j] = True
                frontier.append(int(j))
    return reach


def random_ground_truth(
    d: int,
    regime: str = "flip",
    seed: int = 0,
    edges_per_variable: float = 2.0,
    transient_fraction: float = 0.3,
    spurious_fraction: float = 0.3,
    variables: Sequence[str] | None = None,
    n_tasks: int = 4,
) -> GroundTruth:
    """A random DAG over d variables plus score with about `edges_per_variable * d` edges.

    Spurious variables can be caused by valid ones but never cause them, so they correlate with score
    without reaching it: the test a reward designer needs.
    """
    if regime not in REGIMES:
        raise InputError(f"regime {regime!r} is unknown; choose one of {', '.join(REGIMES)}.")
    if d < 4:
        raise InputError(f"d={d} is too small for a benchmark graph; use d >= 4.")
    rng = np.random.default_rng(seed)
    names = list(variables) if variables is not None else [f"x{i}" for i in range(d)]
    if len(names) != d:
        raise InputError(f"{len(names)} variable names given for d={d}; give exactly d names.")
    n = d + 1
    order = rng.permutation(d)  # topological order among the variables; score comes last
    n_spur = max(1, int(round(spurious_fraction * d)))
    spurious = set(rng.choice(d, n_spur, replace=False).tolist())
    rank = np.empty(d, int)
    rank[order] = np.arange(d)
    allowed = np.zeros((n, n), bool)
    for i in range(d):
        for j in range(d):
            if rank[j] < rank[i] and not (j in spurious and i not in spurious):
                allowed[i, j] = True
    edges = np.zeros((n, n), bool)
    valid_order = [int(v) for v in order if v not in spurious]
    # Every valid variable needs a path to score: link each to a later valid variable or to score.
    for pos, v in enumerate(valid_order):
        later = valid_order[pos + 1 :]
        if not later or rng.random() < 0.3:
            edges[n - 1, v] = True
        else:
            edges[rng.choice(later), v] = True
    target = int(round(edges_per_variable * d))
    cand = np.argwhere(allowed & ~edges)
    extra = max(0, target - int(edges.sum()))
    if extra and len(cand):
        pick = rng.choice(len(cand), min(extra, len(cand)), replace=False)
        edges[cand[pick, 0], cand[pick, 1]] = True
    M = np.where(edges, rng.uniform(0.3, 0.7, (n, n)) * rng.choice([-1.0, 1.0], (n, n)), 0.0)
    diag = rng.uniform(0.2, 0.6, n)
    transient = np.zeros((n, n), bool)
    gate_on = -np.ones((n, n), int)
    ij = np.argwhere(edges)
    k_tr = int(round(transient_fraction * len(ij)))
    for e in rng.choice(len(ij), k_tr, replace=False):
        i, j = ij[e]
        transient[i, j] = True
        others = [k for k in range(d) if k not in (i, j)]
        gate_on[i, j] = int(rng.choice(others))
    gt = GroundTruth(names + [SCORE], M, diag, transient, gate_on, regime)
    gt.tasks = random_tasks(gt, n_tasks, rng)
    return gt


def random_tasks(gt: GroundTruth, n_tasks: int, rng: np.random.Generator) -> dict[str, list[str]]:
    """Tasks over random subsets (70-90 % of the variables) whose union covers every variable."""
    d = gt.n - 1
    tasks: dict[str, list[str]] = {}
    uncovered = set(range(d))
    for t in range(n_tasks):
        k = int(rng.integers(int(0.7 * d), int(0.9 * d) + 1))
        chosen = set(rng.choice(d, k, replace=False).tolist())
        if t == n_tasks - 1:
            chosen |= uncovered
        uncovered -= chosen
        tasks[f"task{t}"] = [gt.variables[i] for i in sorted(chosen)]
    return tasks


def ground_truth_from_edges(
    variables: Sequence[str],
    edges: Sequence[tuple[str, str, float]],
    transient: Sequence[tuple[str, str, str]] = (),
    tasks: dict[str, list[str]] | None = None,
    regime: str = "gate",
    seed: int = 0,
) -> GroundTruth:
    """A hand-written system: `edges` are (source, target, weight), `transient` (source, target, driver)."""
    names = [v for v in variables if v != SCORE] + [SCORE]
    idx = {v: i for i, v in enumerate(names)}
    n = len(names)
    M = np.zeros((n, n))
    for src, dst, w in edges:
        for v in (src, dst):
            if v not in idx:
                raise InputError(f"edge ({src} -> {dst}) names {v!r}, which is not among the variables.")
        if dst == src or src == SCORE:
            raise InputError(f"edge ({src} -> {dst}) is not allowed: no self-loops and nothing leaves score.")
        M[idx[dst], idx[src]] = w
    rng = np.random.default_rng(seed)
    tr = np.zeros((n, n), bool)
    gate_on = -np.ones((n, n), int)
    for src, dst, drv in transient:
        if M[idx[dst], idx[src]] == 0:
            raise InputError(f"transient edge ({src} -> {dst}) is not among the edges; add it to `edges`.")
        tr[idx[dst], idx[src]] = True
        gate_on[idx[dst], idx[src]] = idx[drv]
    gt = GroundTruth(names, M, rng.uniform(0.2, 0.6, n), tr, gate_on, regime)
    gt.tasks = dict(tasks) if tasks else {"task0": names[:-1]}
    return gt


def _task_mask(gt: GroundTruth, task: str) -> np.ndarray:
    present = set(gt.tasks[task]) | {SCORE}
    return np.array([v in present for v in gt.variables])


def _prepare_scale(gt: GroundTruth, rng: np.random.Generator) -> None:
    """Gate thresholds need each driver's spread; estimate it from a static-skeleton pilot run."""
    gt.spread = np.ones(gt.n)
    if gt.regime != "gate":
        return
    pilot = GroundTruth(
        gt.variables, gt.M_inv, gt.diag, np.zeros_like(gt.transient), gt.gate_on, "none", gt.noise
    )
    S = _simulate(pilot, np.ones(gt.n, bool), 4000, rng, np.zeros(gt.n))
    gt.spread = S[500:].std(0) + 1e-12


def _simulate(
    gt: GroundTruth, present: np.ndarray, T: int, rng: np.random.Generator, u: np.ndarray
) -> np.ndarray:
    A = gt.M_inv * present[:, None] * present[None, :]
    s = np.zeros(gt.n)
    out = np.empty((T, gt.n))
    for t in range(T):
        mult = gt.multiplier(s[None])[0]
        s = (A * mult) @ s + gt.diag * s + u + gt.noise * rng.standard_normal(gt.n)
        s = s * present
        out[t] = s
    return out


@dataclass
class Synthetic:
    """What the generator writes: the step and macro tables and the truth behind them."""

    steps: pa.Table
    macro: pa.Table
    truth: GroundTruth


def generate(
    gt: GroundTruth,
    T: int = 20_000,
    seed: int = 0,
    episode_length: int = 500,
    runs_per_task: int = 30,
    macro_noise: float = 0.02,
) -> Synthetic:
    """Simulate T steps in total (split evenly over tasks and episodes) plus `runs_per_task` macro runs.

    Steps: raw values (the distillation standardizes); score is mapped affinely onto [0, 1] so the step
    table's range rule holds without changing the linear structure. Macro: each run's weights w ~ U[0, 1]
    shift the mean of the weighted variables by u = w - 0.5; its summaries are the variables' stationary
    means (I - A)^{-1} u plus noise, and its fitness the score's mean.
    """
    rng = np.random.default_rng(seed)
    _prepare_scale(gt, rng)
    task_names = list(gt.tasks)
    per_task = max(episode_length, T // len(task_names))
    cols: dict[str, list[np.ndarray]] = {"task": [], "run": [], "ep": [], "t": [], "S": [], "mask": []}
    for task in task_names:
        present = _task_mask(gt, task)
        n_ep = max(1, per_task // episode_length)
        for ep in range(n_ep):
            S = _simulate(gt, present, episode_length + 50, rng, np.zeros(gt.n))[50:]
            cols["S"].append(S)
            cols["mask"].append(np.broadcast_to(present, S.shape))
            cols["task"].append(np.full(len(S), task))
            cols["run"].append(np.full(len(S), f"{task}-micro"))
            cols["ep"].append(np.full(len(S), ep))
            cols["t"].append(np.arange(len(S)))
    S = np.concatenate(cols["S"])
    mask = np.concatenate(cols["mask"])
    score = S[:, -1]
    lo, hi = score.min(), score.max()
    score01 = (score - lo) / (hi - lo + 1e-12)
    steps = make_step_table(
        task=np.concatenate(cols["task"]).tolist(),
        run_id=np.concatenate(cols["run"]).tolist(),
        episode=np.concatenate(cols["ep"]).tolist(),
        t=np.concatenate(cols["t"]).tolist(),
        variables={v: S[:, i] for i, v in enumerate(gt.variables[:-1])},
        present={v: mask[:, i] for i, v in enumerate(gt.variables[:-1])},
        score=score01,
        success=score01 > 0.8,
    )
    macro = macro_table(gt, runs_per_task, rng, macro_noise)
    return Synthetic(steps, macro, gt)


def macro_table(
    gt: GroundTruth, runs_per_task: int, rng: np.random.Generator, noise: float = 0.02
) -> pa.Table:
    """One row per simulated RL run: weights on the task's components, mean summaries and fitness."""
    d = gt.n - 1
    rows: dict[str, list] = {"task": [], "spec": [], "run": [], "seed": [], "fitness": []}
    weights: dict[str, list[float | None]] = {v: [] for v in gt.variables[:-1]}
    summaries: dict[str, list[float | None]] = {v: [] for v in gt.variables[:-1]}
    for task in gt.tasks:
        present = _task_mask(gt, task)
        # The mean multiplier of a transient edge under a symmetric state: 0 for flips, ~gain/10 for gates.
        mean_mult = {"flip": 0.0, "gate": GATE_GAIN * 0.1, "none": 1.0}[gt.regime]
        A = np.where(gt.transient, gt.M_inv * mean_mult, gt.M_inv) * present[:, None] * present[None, :]
        A = A + np.diag(gt.diag)
        total = np.linalg.inv(np.eye(gt.n) - A)
        for r in range(runs_per_task):
            w = np.where(present[:d], rng.uniform(0, 1, d), np.nan)
            u = np.zeros(gt.n)
            u[:d] = np.nan_to_num(w - 0.5)
            m = total @ u + noise * rng.standard_normal(gt.n)
            m = m * present
            rows["task"].append(task)
            rows["spec"].append(f"{task}-spec")
            rows["run"].append(f"{task}-run{r}")
            rows["seed"].append(r)
            rows["fitness"].append(float(m[-1]))
            for i, v in enumerate(gt.variables[:-1]):
                weights[v].append(None if np.isnan(w[i]) else float(w[i]))
                summaries[v].append(float(m[i]) if present[i] else None)
    return make_macro_table(
        task=rows["task"],
        spec_id=rows["spec"],
        run_id=rows["run"],
        seed=rows["seed"],
        weights=weights,
        fitness=rows["fitness"],
        summaries=summaries,
    )


def write_dataset(syn: Synthetic, folder: str | Path, command: str = "") -> Path:
    """Write steps.parquet, macro.parquet and truth.json (the ground truth; it marks the data synthetic)."""
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    write_table(syn.steps, out / "steps.parquet")
    write_table(syn.macro, out / "macro.parquet")
    gt = syn.truth
    truth = {
        "variables": gt.variables,
        "M_inv": gt.M_inv.tolist(),
        "transient": gt.transient.tolist(),
        "regime": gt.regime,
        "tasks": gt.tasks,
        "valid": gt.valid,
        "spurious": gt.spurious,
        "command": command,
    }
    (out / "truth.json").write_text(json.dumps(truth, indent=1))
    return out
