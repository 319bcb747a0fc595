"""ROC AUC by ranks (Mann-Whitney U, ties count one half) and its per-class bootstrap interval.

The paper's pairwise distinguishability accuracy over n₁·n₀ (success, failure) pairs is

    AUC = P(R̄_success > R̄_fail) + ½·P(R̄_success = R̄_fail),

which equals U / (n₁·n₀) with U = Σ rank(success) − n₁(n₁+1)/2 under mid-ranks; one sort, O(n log n).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from crwm.errors import InputError


def _split(scores: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    labels = np.asarray(labels).reshape(-1)
    if scores.shape != labels.shape:
        raise InputError(f"AUC: {scores.size} scores but {labels.size} labels; give one label per score.")
    if not np.isfinite(scores).all():
        raise InputError("AUC: scores contain NaN or inf; drop or fix those trajectories first.")
    labels = labels.astype(bool)
    return scores[labels], scores[~labels]


def midranks(x: np.ndarray) -> np.ndarray:
    """1-based ranks of `x` with tied values sharing the mean of their ranks."""
    order = np.argsort(x, kind="mergesort")
    xs = x[order]
    # Start of each run of equal values in sorted order; a run [a, b) gets rank (a + 1 + b) / 2.
    starts = np.flatnonzero(np.r_[True, xs[1:] != xs[:-1]])
    ends = np.r_[starts[1:], xs.size]
    run_rank = (starts + 1 + ends) / 2.0
    ranks = np.empty(x.size, dtype=np.float64)
    ranks[order] = np.repeat(run_rank, ends - starts)
    return ranks


def rank_auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """P(score of a positive > score of a negative) + ½·P(equal), in O(n log n).

    scores: (n,) finite floats; labels: (n,) bool (True = success). Both classes must be present.
    """
    pos, neg = _split(scores, labels)
    n1, n0 = pos.size, neg.size
    if n1 == 0 or n0 == 0:
        raise InputError(
            f"AUC needs both classes; got {n1} successes and {n0} failures. "
            "Add trajectories of the missing class."
        )
    ranks = midranks(np.concatenate([pos, neg]))
    U = ranks[:n1].sum() - n1 * (n1 + 1) / 2.0
    return float(U / (n1 * n0))


@dataclass(frozen=True)
class BootstrapCI:
    """A percentile interval of the AUC from resampling each class separately."""

    low: float
    high: float
    confidence: float
    n_resamples: int
    seed: int


def _class_counts(rng: np.random.Generator, n: int, b: int) -> np.ndarray:
    """(n, b) counts: how often each of n items is drawn in each of b resamples of n draws with replacement."""
    dtype = np.int32 if n * b < 2**31 else np.int64
    draws = rng.integers(0, n, size=(b, n), dtype=dtype)
    draws *= b
    draws += np.arange(b, dtype=draws.dtype).reshape(b, 1)
    return np.bincount(draws.ravel(), minlength=n * b).reshape(n, b)


def bootstrap_aucs(
    score_sets: Sequence[np.ndarray],
    labels: np.ndarray,
    n_resamples: int = 1000,
    confidence: float = 0.95,
    seed: int = 0,
    block: int = 128,
) -> list[BootstrapCI]:
    """Percentile CIs of the AUC of each score vector, resampling successes and failures separately.

    A resample is a pair of count vectors (w₁ over successes, w₀ over failures; class sizes stay fixed),
    shared by all score vectors so their intervals come from the same resampled trajectories. With
    failures sorted once per vector, AUC* = Σᵢ w₁ᵢ·(W₀(<xᵢ) + W₀(≤xᵢ)) / (2·n₁·n₀), W₀ the cumulative
    failure counts: O(n) per resample in exact integer arithmetic. `block` resamples are drawn at a
    time, laid out (items, resamples) so that the cumulative sum runs over contiguous rows.
    """
    if not 0.0 < confidence < 1.0:
        raise InputError(f"confidence={confidence} must lie strictly between 0 and 1, e.g. 0.95.")
    if n_resamples < 1:
        raise InputError(f"n_bootstrap={n_resamples} must be at least 1 (1000 is the default).")
    prepared = []
    for scores in score_sets:
        pos, neg = _split(scores, labels)
        if pos.size == 0 or neg.size == 0:
            raise InputError(f"bootstrap needs both classes; got {pos.size} successes and {neg.size} failures.")
        order = np.argsort(neg, kind="mergesort")
        neg_sorted = neg[order]
        # Failures strictly below each success, and below or tied (indexes into the cumulative counts).
        below = np.searchsorted(neg_sorted, pos, side="left")
        upto = np.searchsorted(neg_sorted, pos, side="right")
        prepared.append((order, below, upto))
    n1, n0 = int(np.count_nonzero(labels)), int(np.size(labels) - np.count_nonzero(labels))
    rng = np.random.default_rng(seed)
    aucs = np.empty((len(prepared), n_resamples), dtype=np.float64)
    for start in range(0, n_resamples, block):
        b = min(block, n_resamples - start)
        w1, w0 = _class_counts(rng, n1, b), _class_counts(rng, n0, b)
        cum = np.zeros((n0 + 1, b), dtype=np.int64)
        for k, (order, below, upto) in enumerate(prepared):
            np.cumsum(w0[order], axis=0, out=cum[1:])
            twice = (w1 * (cum[below] + cum[upto])).sum(axis=0)
            aucs[k, start : start + b] = twice / (2.0 * n1 * n0)
    alpha = (1.0 - confidence) / 2.0
    out = []
    for row in aucs:
        low, high = np.quantile(row, [alpha, 1.0 - alpha])
        out.append(BootstrapCI(float(low), float(high), confidence, n_resamples, seed))
    return out


def bootstrap_auc(
    scores: np.ndarray,
    labels: np.ndarray,
    n_resamples: int = 1000,
    confidence: float = 0.95,
    seed: int = 0,
) -> BootstrapCI:
    """Percentile CI of one score vector's AUC; see `bootstrap_aucs`."""
    return bootstrap_aucs([scores], labels, n_resamples=n_resamples, confidence=confidence, seed=seed)[0]


def roc_curve(scores: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """False- and true-positive rates at every distinct threshold, from (0, 0) to (1, 1)."""
    pos, neg = _split(scores, labels)
    x = np.concatenate([pos, neg])
    y = np.r_[np.ones(pos.size), np.zeros(neg.size)]
    order = np.argsort(-x, kind="mergesort")
    xs, ys = x[order], y[order]
    # Tied scores move the curve diagonally, which is what makes its area the tie-aware AUC.
    last = np.r_[np.flatnonzero(xs[1:] != xs[:-1]), xs.size - 1]
    tp = np.cumsum(ys)[last]
    fp = (last + 1) - tp
    return np.r_[0.0, fp / max(neg.size, 1)], np.r_[0.0, tp / max(pos.size, 1)]
