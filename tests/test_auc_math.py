"""The AUC of R̄: rank formula against the brute-force pairwise count, bootstrap, ROC, refusals."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.metrics import roc_auc_score

from crwm.errors import InputError
from crwm.offline.auc import bootstrap_auc, midranks, rank_auc, roc_curve
from crwm.offline.report import alignment_report
from crwm.offline.score import TrajectoryScores
from crwm.trajectories.source import TrajectoryKeys


def brute_force_auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """Every (success, failure) pair: 1 if the success scores higher, ½ on a tie."""
    pos, neg = scores[labels], scores[~labels]
    wins = (pos[:, None] > neg[None, :]).sum() + 0.5 * (pos[:, None] == neg[None, :]).sum()
    return float(wins / (pos.size * neg.size))


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.tuples(st.integers(-4, 4), st.booleans()), min_size=2, max_size=60).filter(
        lambda xs: any(b for _, b in xs) and not all(b for _, b in xs)
    ),
    st.sampled_from([1.0, 0.25, 1e-3]),
)
def test_rank_auc_equals_pairwise_count_with_ties(pairs: list[tuple[int, bool]], scale: float) -> None:
    # Few distinct integer values force many ties, the case a naive rank formula gets wrong.
    scores = np.array([v for v, _ in pairs], dtype=float) * scale
    labels = np.array([b for _, b in pairs])
    assert rank_auc(scores, labels) == pytest.approx(brute_force_auc(scores, labels), abs=1e-12)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_rank_auc_matches_pairwise_and_sklearn_on_continuous_data(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 200))
    labels = rng.random(n) < 0.5
    labels[0], labels[1] = True, False
    scores = rng.normal(size=n) + labels * rng.uniform(0, 2)
    expected = brute_force_auc(scores, labels)
    assert rank_auc(scores, labels) == pytest.approx(expected, abs=1e-12)
    assert roc_auc_score(labels, scores) == pytest.approx(expected, abs=1e-12)


def test_midranks_share_the_mean_rank() -> None:
    assert midranks(np.array([3.0, 1.0, 3.0, 2.0, 3.0])).tolist() == [4.0, 1.0, 4.0, 2.0, 4.0]


def test_perfect_reversed_and_tied_separation() -> None:
    y = np.array([True] * 3 + [False] * 4)
    assert rank_auc(np.r_[5, 6, 7, 1, 2, 3, 4], y) == 1.0
    assert rank_auc(-np.r_[5, 6, 7, 1, 2, 3, 4], y) == 0.0
    assert rank_auc(np.zeros(7), y) == 0.5


def test_roc_area_is_the_tie_aware_auc() -> None:
    rng = np.random.default_rng(3)
    scores = rng.integers(0, 5, size=80).astype(float)
    labels = rng.random(80) < 0.4
    fpr, tpr = roc_curve(scores, labels)
    assert fpr[0] == tpr[0] == 0.0 and fpr[-1] == tpr[-1] == 1.0
    assert np.trapezoid(tpr, fpr) == pytest.approx(rank_auc(scores, labels), abs=1e-12)


def test_bootstrap_is_seeded_and_agrees_with_index_resampling() -> None:
    rng = np.random.default_rng(0)
    labels = np.r_[np.ones(40, bool), np.zeros(60, bool)]
    scores = rng.normal(size=100) + 0.8 * labels
    a = bootstrap_auc(scores, labels, n_resamples=2000, seed=7)
    assert a == bootstrap_auc(scores, labels, n_resamples=2000, seed=7)
    assert a != bootstrap_auc(scores, labels, n_resamples=2000, seed=8)
    assert a.low < rank_auc(scores, labels) < a.high
    # The textbook way: resample indices within each class, recompute the AUC each time.
    pos, neg = scores[labels], scores[~labels]
    r = np.random.default_rng(99)
    naive = [
        brute_force_auc(np.r_[r.choice(pos, pos.size), r.choice(neg, neg.size)], labels) for _ in range(2000)
    ]
    lo, hi = np.quantile(naive, [0.025, 0.975])
    assert a.low == pytest.approx(lo, abs=0.025) and a.high == pytest.approx(hi, abs=0.025)


def test_bootstrap_of_perfect_separation_is_degenerate_at_one() -> None:
    labels = np.r_[np.ones(10, bool), np.zeros(10, bool)]
    ci = bootstrap_auc(np.r_[np.arange(10) + 100.0, np.arange(10)], labels, n_resamples=200)
    assert ci.low == ci.high == 1.0


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(InputError, match="both classes"):
        rank_auc(np.ones(3), np.ones(3, bool))
    with pytest.raises(InputError, match="NaN or inf"):
        rank_auc(np.array([1.0, np.nan]), np.array([True, False]))
    with pytest.raises(InputError, match="confidence"):
        bootstrap_auc(np.arange(4.0), np.array([1, 1, 0, 0], bool), confidence=1.5)


def _scores(mean_reward: np.ndarray, success: np.ndarray, nonfinite: np.ndarray | None = None,
            components: dict[str, np.ndarray] | None = None) -> TrajectoryScores:
    keys = TrajectoryKeys()
    n = mean_reward.size
    for i in range(n):
        keys.task.append("FetchPush-v4")
        keys.run_id.append("scripted" if success[i] else "offset_goal")
        keys.episode.append(i)
    components = components or {}
    return TrajectoryScores(
        keys=keys, mean_reward=mean_reward, success=success, n_steps=np.full(n, 50),
        nonfinite=np.zeros(n, np.int64) if nonfinite is None else nonfinite,
        components=components, component_nonfinite={k: np.zeros(n, np.int64) for k in components},
    )


def test_report_refuses_a_single_class_instead_of_calling_it_perfect() -> None:
    with pytest.raises(InputError, match="all 6 trajectories are successes.*not 1.0"):
        alignment_report(_scores(np.arange(6.0), np.ones(6, bool)))
    with pytest.raises(InputError, match="are failures"):
        alignment_report(_scores(np.arange(6.0), np.zeros(6, bool)))


def test_report_names_the_trajectories_with_nan_or_inf() -> None:
    bad = np.zeros(8, np.int64)
    bad[[2, 5]] = [3, 50]
    with pytest.raises(InputError, match=r"2 trajectories: FetchPush-v4/scripted/ep2 \(3 steps\), "
                                         r"FetchPush-v4/offset_goal/ep5 \(50 steps\)"):
        alignment_report(_scores(np.arange(8.0), np.arange(8) % 2 == 0, nonfinite=bad))


def test_report_warns_on_small_classes_and_constant_reward(tmp_path) -> None:
    y = np.array([True] * 3 + [False] * 10)
    small = alignment_report(_scores(np.r_[np.ones(3), np.zeros(10)], y), n_bootstrap=100)
    assert small.auc == 1.0 and any("fewer than 5 per class" in w for w in small.warnings)
    y = np.array([True] * 6 + [False] * 6)
    const = alignment_report(_scores(np.full(12, -0.2), y, components={"gap": np.full(12, 1.0)}),
                             n_bootstrap=100, plot=tmp_path / "roc.png")
    assert const.auc == 0.5 and const.ci_low == const.ci_high == 0.5
    assert any("same (-0.2) for every trajectory" in w for w in const.warnings)
    assert const.components[0].note and "constant" in const.components[0].note
    assert (tmp_path / "roc.png").stat().st_size > 10_000


def test_report_gives_component_aucs_and_per_trajectory_means() -> None:
    rng = np.random.default_rng(1)
    y = np.r_[np.ones(25, bool), np.zeros(25, bool)]
    progress = y + 0.3 * rng.normal(size=50)
    noise = rng.normal(size=50)
    r = alignment_report(_scores(progress - 0.1 * noise, y, components={"progress": progress, "noise": noise}),
                         n_bootstrap=200)
    by = {c.name: c for c in r.components}
    assert by["progress"].auc == pytest.approx(rank_auc(progress, y))
    assert by["progress"].auc > 0.9 and 0.2 < by["noise"].auc < 0.8
    assert r.n_pairs == 625 and len(r.trajectories) == 50
    third = next(t for t in r.trajectories if t.episode == 3)
    assert third.success and third.mean_reward == pytest.approx(progress[3] - 0.1 * noise[3])
