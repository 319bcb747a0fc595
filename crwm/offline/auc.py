"""ROC AUC by ranks (Mann-Whitney U, ties count one half) and its per-class bootstrap interval.

The paper's pairwise distinguishability accuracy over n₁·n₀ (success, failure) pairs is

    AUC = P(R̄_success > R̄_fail) + ½·P(R̄_success = R̄_fail),

which equals U / (n₁·n₀) with U = Σ rank(success) − n₁(n₁+1)/2 under mid-ranks; one sort, O(n log n).
"""

from __future__ import annotations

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


def bootstrap_auc(
    scores: np.ndarray,
    labels: np.ndarray,
    n_resamples: int = 1000,
    confidence: float = 0.95,
    seed: int = 0,
    block: int = 64,
) -> BootstrapCI:
    """Percentile CI of the AUC, resampling successes and failures separately (class sizes stay fixed).

    A resample is a pair of multinomial count vectors (w₁ over successes, w₀ over failures), so
    AUC* = Σᵢ w₁ᵢ·(W₀(<xᵢ) + ½·W₀(=xᵢ)) / (n₁·n₀), where W₀ are cumulative failure counts in sorted
    order. After one sort each resample costs O(n); `block` resamples are drawn at a time to bound memory.
    """
    if not 0.0 < confidence < 1.0:
        raise InputError(f"confidence={confidence} must lie strictly between 0 and 1, e.g. 0.95.")
    if n_resamples < 1:
        raise InputError(f"n_bootstrap={n_resamples} must be at least 1 (1000 is the default).")
    pos, neg = _split(scores, labels)
    n1, n0 = pos.size, neg.size
    if n1 == 0 or n0 == 0:
        raise InputError(f"bootstrap needs both classes; got {n1} successes and {n0} failures.")
    order = np.argsort(neg, kind="mergesort")
    neg_sorted = neg[order]
    below = np.searchsorted(neg_sorted, pos, side="left")  # failures strictly below each success
    upto = np.searchsorted(neg_sorted, pos, side="right")  # ... below or tied
    rng = np.random.default_rng(seed)
    aucs = np.empty(n_resamples, dtype=np.float64)
    p1, p0 = np.full(n1, 1.0 / n1), np.full(n0, 1.0 / n0)
    for start in range(0, n_resamples, block):
        b = min(block, n_resamples - start)
        w1 = rng.multinomial(n1, p1, size=b).astype(np.float64)
        w0 = rng.multinomial(n0, p0, size=b)[:, order]
        cum = np.concatenate([np.zeros((b, 1)), np.cumsum(w0, axis=1, dtype=np.float64)], axis=1)
        kernel = (cum[:, below] + cum[:, upto]) / 2.0
        aucs[start : start + b] = (w1 * kernel).sum(axis=1) / (n1 * n0)
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(aucs, [alpha, 1.0 - alpha])
    return BootstrapCI(float(low), float(high), confidence, n_resamples, seed)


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
