"""Threshold, valid/spurious classification, subgraphs and the matrix convention."""

from __future__ import annotations

import itertools

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from crwm.artifact import CRWMArtifact, Provenance, from_peer, to_peer
from crwm.errors import InputError
from crwm.graph import CausalGraph, two_means_split, two_means_threshold

# Subnormal magnitudes are excluded: the midpoint of 0 and 5e-324 underflows to 0.
finite = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False, allow_infinity=False).filter(
    lambda v: v == 0 or abs(v) > 1e-12
)


def brute_force_sse(x: np.ndarray) -> float:
    """Minimum within-cluster SSE over every 2-partition of the points (not only contiguous ones)."""
    best = np.inf
    n = len(x)
    for mask in itertools.product([False, True], repeat=n):
        m = np.array(mask)
        if m.all() or not m.any():
            continue
        sse = ((x[m] - x[m].mean()) ** 2).sum() + ((x[~m] - x[~m].mean()) ** 2).sum()
        best = min(best, sse)
    return float(best)


@given(st.lists(finite, min_size=2, max_size=9))
@settings(max_examples=150, deadline=None)
def test_two_means_matches_brute_force_optimum(values: list[float]) -> None:
    x = np.abs(np.array(values))
    tau, mu_lo, mu_hi = two_means_split(values)
    if np.ptp(x) == 0:
        assert tau == pytest.approx(x[0] / 2)
        return
    lo, hi = x[x < tau], x[x >= tau]
    assert lo.size and hi.size
    sse = ((lo - lo.mean()) ** 2).sum() + ((hi - hi.mean()) ** 2).sum()
    assert sse == pytest.approx(brute_force_sse(x), rel=1e-9, abs=1e-9)
    assert tau == pytest.approx((lo.mean() + hi.mean()) / 2)
    assert mu_lo <= tau <= mu_hi


def test_two_means_degenerate_inputs() -> None:
    assert two_means_threshold([0.0, 0.0, 0.0]) == 0.0
    assert two_means_threshold([0.4]) == pytest.approx(0.2)
    assert two_means_threshold([-0.3, 0.3]) == pytest.approx(0.15)
    assert two_means_threshold([0.0, 0.0, 1.0, 1.1]) == pytest.approx((0 + 1.05) / 2)
    with pytest.raises(InputError, match="no values"):
        two_means_threshold([])
    with pytest.raises(InputError, match="non-finite"):
        two_means_threshold([0.1, float("nan")])


def test_small_graph_classification(artifact: CRWMArtifact) -> None:
    g = CausalGraph(artifact)
    assert 0.05 < g.tau < 0.4
    cls = g.classify(["hand_object_distance", "object_velocity", "gripper_opening", "pot_position"])
    assert cls.valid == ["hand_object_distance"]
    assert cls.spurious == ["object_velocity", "gripper_opening"]
    assert cls.not_covered == ["pot_position"]
    assert g.classify().spurious == ["object_velocity", "gripper_opening", "action_magnitude"]
    triplets = [e.triplet() for e in g.edges()]
    assert triplets[0] == ["object_goal_distance", "score", 1.0, -1]
    assert {(t[0], t[1]) for t in triplets} == {
        ("hand_object_distance", "is_grasped"),
        ("is_grasped", "object_goal_distance"),
        ("object_goal_distance", "score"),
        ("object_velocity", "gripper_opening"),
    }


def test_subgraph_keeps_intermediate_nodes(artifact: CRWMArtifact) -> None:
    g = CausalGraph(artifact)
    nodes = g.subgraph_nodes(["hand_object_distance", "object_velocity"])
    assert nodes == ["hand_object_distance", "is_grasped", "object_goal_distance", "object_velocity", "score"]
    effect = g.effect_on_score()
    assert effect["hand_object_distance"] == pytest.approx(-0.6 * -0.5 * -0.7)
    assert effect["object_velocity"] == 0.0


def test_score_column_and_diagonal_are_never_edges() -> None:
    names = ["a", "b", "score"]
    M = np.array([[0.9, 0.0, 5.0], [0.8, 0.9, 0.0], [0.0, 0.7, 0.0]])  # score -> a is masked out
    g = CausalGraph(CRWMArtifact.from_matrices(M, names, Provenance(kind="synthetic")))
    assert {(e.source, e.target) for e in g.edges()} == {("a", "b"), ("b", "score")}
    assert g.classify().valid == ["a", "b"]


@st.composite
def random_graphs(draw: st.DrawFn) -> np.ndarray:
    n = draw(st.integers(3, 8))
    entries = draw(st.lists(st.sampled_from([0.0, 0.0, 0.0, 0.01, 0.5, -0.6, 0.9]), min_size=n * n, max_size=n * n))
    return np.array(entries).reshape(n, n)


@given(random_graphs())
@settings(max_examples=100, deadline=None)
def test_valid_set_matches_reference_path_search(M: np.ndarray) -> None:
    n = M.shape[0]
    names = [f"v{i}" for i in range(n - 1)] + ["score"]
    g = CausalGraph(CRWMArtifact.from_matrices(M, names, Provenance(kind="synthetic")))
    ref = nx.DiGraph()
    ref.add_nodes_from(names)
    es = np.abs(M)
    cand = ~np.eye(n, dtype=bool)
    cand[:, n - 1] = False
    for i, j in zip(*np.nonzero(cand & (es > g.tau)), strict=True):
        ref.add_edge(names[j], names[i])
    expected = {v for v in names[:-1] if nx.has_path(ref, v, "score")}
    cls = g.classify()
    assert set(cls.valid) == expected
    assert set(cls.spurious) == set(names[:-1]) - expected


@given(random_graphs())
@settings(max_examples=50, deadline=None)
def test_peer_conversion_round_trips_and_orients_edges(M: np.ndarray) -> None:
    W = to_peer(M)
    assert np.array_equal(from_peer(W), M)
    peer = nx.from_numpy_array(W, create_using=nx.DiGraph)  # networkx reads W[i, j] as i -> j, like dagma
    ours = {(j, i) for i, j in zip(*np.nonzero(M), strict=True)}
    assert set(peer.edges) == ours
