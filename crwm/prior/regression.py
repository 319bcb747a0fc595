"""Classical offline priors from the macro table: intervention regressions with bootstrap confidence.

Reward weights are sampled at random, so they are do-interventions on the reward. Two estimators:

`fitness`       edges into score only: fitness regressed on the (standardized) weights with task fixed
                effects. Needs nothing but weights and fitness, so it works on any macro table (the
                authors' BiDexHands file included). It measures total effects, so an indirect cause of
                score shows up as a direct edge; the joint optimization corrects that from transitions.
`intervention`  every edge: each variable's run summary regressed on the other summaries plus its own
                weight (the instrument that moves it), and fitness on all summaries. Under a linear
                stationary model m = A m + u this recovers the direct effects A[i, j] / (1 - A[i, i]).
                Falls back to `fitness` when the table carries no summaries.

Coefficients are standardized (per SD of regressor and target) and averaged over bootstrap resamples
drawn within tasks; `support` is the fraction of resamples agreeing with the mean's sign.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from crwm.dataset import SUMMARY, WEIGHT, macro_components, macro_summaries
from crwm.errors import DatasetError
from crwm.prior.base import PriorContext, RawPrior

RIDGE = 1e-3


@dataclass
class MacroArrays:
    """The macro table as arrays over `variables`: NaN where a component is not in a run's spec."""

    weights: np.ndarray  # (R, d)
    summaries: np.ndarray | None  # (R, d)
    fitness: np.ndarray  # (R,)
    task: np.ndarray  # (R,) int


def macro_arrays(macro: pa.Table, variables: list[str]) -> MacroArrays:
    comps, summ = set(macro_components(macro)), set(macro_summaries(macro))
    R = macro.num_rows

    def column(prefix: str, name: str, have: set[str]) -> np.ndarray:
        if name not in have:
            return np.full(R, np.nan)
        return np.array([np.nan if x is None else x for x in macro.column(prefix + name).to_pylist()], float)

    W = np.stack([column(WEIGHT, v, comps) for v in variables], axis=1)
    S = np.stack([column(SUMMARY, v, summ) for v in variables], axis=1) if summ & set(variables) else None
    F = np.asarray(macro.column("fitness").to_pylist(), float)
    task = macro.column("task").combine_chunks().dictionary_encode().indices.to_numpy(zero_copy_only=False)
    return MacroArrays(W, S, F, task.astype(int))


def _within(X: np.ndarray, task: np.ndarray) -> np.ndarray:
    """Subtract each task's mean (task fixed effects); NaN (absent) entries become 0."""
    X = X.copy()
    for t in np.unique(task):
        rows = task == t
        seen = ~np.isnan(X[rows])
        mu = np.where(seen, X[rows], 0.0).sum(0) / np.maximum(seen.sum(0), 1)
        X[rows] = X[rows] - np.nan_to_num(mu)
    return np.nan_to_num(X)


def _standardized_fit(X: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Ridge coefficients of y on X, both scaled to unit SD; constant columns get 0."""
    sx = X.std(0)
    sy = y.std()
    if sy == 0:
        return np.zeros(X.shape[1])
    keep = sx > 0
    Z = X[:, keep] / sx[keep]
    G = Z.T @ Z / len(y) + RIDGE * np.eye(Z.shape[1])
    beta = np.zeros(X.shape[1])
    beta[keep] = np.linalg.solve(G, Z.T @ (y / sy) / len(y))
    return beta


def _bootstrap(fit, task: np.ndarray, n_boot: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean of fit(rows) over resamples drawn within tasks, and sign agreement with that mean."""
    rng = np.random.default_rng(seed)
    groups = [np.flatnonzero(task == t) for t in np.unique(task)]
    draws = []
    for _ in range(max(1, n_boot)):
        rows = np.concatenate([rng.choice(g, len(g), replace=True) for g in groups])
        draws.append(fit(rows))
    B = np.stack(draws)
    mean = B.mean(0)
    support = (np.sign(B) == np.sign(mean)).mean(0) * (mean != 0)
    return mean, support


class FitnessRegression:
    """Edges into score from fitness ~ weights, task fixed effects, bootstrap confidence."""

    name = "fitness"

    def estimate(self, macro: pa.Table, variables: list[str], context: PriorContext) -> RawPrior:
        names = [v for v in variables if v != "score"]
        a = macro_arrays(macro, names)
        n = len(names) + 1
        W, F = _within(a.weights, a.task), _within(a.fitness[:, None], a.task)[:, 0]
        if not np.isfinite(F).all() or F.std() == 0:
            raise DatasetError(
                "macro table: fitness does not vary within any task, so no prior can be estimated."
            )
        coef, support = _bootstrap(
            lambda r: _standardized_fit(W[r], F[r]), a.task, context.bootstrap, context.seed
        )
        M = np.zeros((n, n))
        S = np.zeros((n, n))
        M[-1, :-1], S[-1, :-1] = coef, support
        missing = [v for v in names if np.isnan(a.weights[:, names.index(v)]).all()]
        notes = [f"no weight column for {missing}; their edges into score are 0."] if missing else []
        return RawPrior(M, names + ["score"], self.name, S, notes)


class InterventionRegression:
    """Direct effects among variables and into score from run summaries instrumented by the weights."""

    name = "intervention"

    def estimate(self, macro: pa.Table, variables: list[str], context: PriorContext) -> RawPrior:
        names = [v for v in variables if v != "score"]
        a = macro_arrays(macro, names)
        if a.summaries is None:
            raw = FitnessRegression().estimate(macro, variables, context)
            raw.provider = self.name
            raw.notes.append(
                "the macro table has no summary.<variable> columns; only edges into score estimated."
            )
            return raw
        d = len(names)
        Sm = _within(a.summaries, a.task)
        W = _within(a.weights, a.task)
        F = _within(a.fitness[:, None], a.task)[:, 0]
        present = ~np.isnan(a.summaries)

        def fit(rows: np.ndarray) -> np.ndarray:
            M = np.zeros((d + 1, d + 1))
            for i in range(d):
                r = rows[present[rows, i]]
                if len(r) < 5:
                    continue
                others = [j for j in range(d) if j != i]
                X = np.column_stack([Sm[r][:, others], W[r, i]])
                M[i, others] = _standardized_fit(X, Sm[r, i])[:-1]
            M[d, :d] = _standardized_fit(Sm[rows], F[rows])
            return M

        M, support = _bootstrap(fit, a.task, context.bootstrap, context.seed)
        return RawPrior(M, names + ["score"], self.name, support)
