"""The ground-truth generator, the EMD model, the ALM fit (ablations, determinism, resume) and edge scores."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from sklearn.metrics import roc_auc_score

from crwm.dataset import transition_pairs, validate_macro_table, validate_step_table
from crwm.distill import DEFAULT_EDGE_SCORE, DistillConfig, distill_tables, edge_scores, fit, standardize
from crwm.distill.generator import generate, ground_truth_from_edges, random_ground_truth
from crwm.distill.model import EMD, dag_h
from crwm.errors import InputError
from crwm.graph import CausalGraph, two_means_threshold
from crwm.prior import candidate_mask

FAST = {"outer": 3, "inner": 120, "batch": 512, "lr": 1e-2}


@pytest.fixture(scope="module")
def flip():
    gt = random_ground_truth(6, "flip", seed=1, n_tasks=2)
    return generate(gt, T=6000, seed=1)


def test_generator_truth_is_a_dag_with_valid_and_spurious_variables(flip):
    gt = flip.truth
    assert gt.variables[-1] == "score" and np.all(gt.M_inv[:, -1] == 0)
    assert dag_h(torch.tensor(gt.M_inv)).item() == pytest.approx(0.0, abs=1e-9)
    assert gt.valid and gt.spurious and set(gt.valid).isdisjoint(gt.spurious)
    w = np.abs(gt.M_inv[gt.edges])
    assert w.min() >= 0.3 and w.max() <= 0.7
    assert 0 < gt.transient.sum() < gt.edges.sum()
    validate_step_table(flip.steps)
    validate_macro_table(flip.macro)
    assert flip.macro.num_rows == 2 * 30


def test_generator_is_deterministic_and_tasks_hide_their_absent_variables(flip):
    again = generate(random_ground_truth(6, "flip", seed=1, n_tasks=2), T=6000, seed=1)
    assert again.steps.equals(flip.steps)
    tr = transition_pairs(flip.steps)
    absent = ~tr.mask[:, :-1]
    assert absent.any() and np.all(tr.prev[:, :-1][absent] == 0)


def test_flip_edges_cancel_on_average():
    gt = ground_truth_from_edges(
        ["a", "b", "c"], [("a", "b", 0.6), ("c", "score", 0.5)], [("a", "b", "c")], regime="flip"
    )
    mult = gt.multiplier(np.random.default_rng(0).standard_normal((4000, 4)))
    assert abs(mult[:, 1, 0].mean()) < 0.05 and set(np.unique(mult[:, 1, 0])) == {-1.0, 1.0}
    with pytest.raises(InputError, match="not among the variables"):
        ground_truth_from_edges(["a"], [("a", "zz", 0.5)])


def test_emd_prediction_matches_the_formula():
    torch.manual_seed(0)
    n = 4
    m = EMD(n, torch.tensor(candidate_mask(n)), hidden=8, bound=2.0)
    with torch.no_grad():
        m.W.normal_()
        m.diag.uniform_()
        m.net[-1].weight.normal_()  # type: ignore[index, union-attr]
    s = torch.randn(16, n)
    inst = m.M_inv * (1 + m.M_trans(s))
    expected = torch.einsum("bij,bj->bi", inst, s) + m.diag * s
    assert torch.allclose(m(s), expected, atol=1e-5)
    assert m.M_trans(s).abs().max() < 2.0
    assert torch.all(m.M_inv.diagonal() == 0) and torch.all(m.M_inv[:, -1] == 0)


def test_dag_h_is_zero_on_dags_positive_on_cycles_and_infinite_outside_its_domain():
    M = torch.tensor([[0.0, 0.0], [0.5, 0.0]])
    assert dag_h(M).item() == pytest.approx(0.0, abs=1e-7)
    assert dag_h(torch.tensor([[0.0, 0.5], [0.5, 0.0]])).item() > 0
    assert torch.isinf(dag_h(torch.tensor([[0.0, 1.5], [1.5, 0.0]])))


def test_fit_recovers_a_static_graph_and_meets_the_dag_constraint():
    gt = random_ground_truth(5, "none", seed=2, n_tasks=1)
    data = standardize(transition_pairs(generate(gt, T=5000, seed=2).steps))
    result = fit(data, None, None, DistillConfig(**FAST))
    cand = candidate_mask(gt.n)
    scores = edge_scores(result.model, data.prev, data.mask)["contribution_root"][cand]
    assert roc_auc_score(gt.edges[cand], scores) > 0.95
    pred = scores > two_means_threshold(scores)
    assert 2 * (pred & gt.edges[cand]).sum() / (pred.sum() + gt.edges[cand].sum()) > 0.85
    assert result.h < 1e-2
    assert [h["lambda"] for h in result.history][0] == pytest.approx(0.1)


def test_fit_is_deterministic_for_a_seed(flip):
    data = standardize(transition_pairs(flip.steps))
    cfg = DistillConfig(**{**FAST, "outer": 1, "inner": 60})
    a, b = fit(data, None, None, cfg), fit(data, None, None, cfg)
    assert np.array_equal(a.M_inv, b.M_inv)
    c = fit(data, None, None, DistillConfig(**{**FAST, "outer": 1, "inner": 60, "seed": 1}))
    assert not np.array_equal(a.M_inv, c.M_inv)


def test_interrupted_fit_resumes_to_the_same_result(flip, tmp_path):
    data = standardize(transition_pairs(flip.steps))
    cfg = DistillConfig(**{**FAST, "outer": 2, "inner": 50})
    whole = fit(data, None, None, cfg)
    ckpt = tmp_path / "run.ckpt"

    def stop(done: int, total: int) -> None:
        if done == 70:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        fit(data, None, None, cfg, checkpoint=ckpt, checkpoint_every=10, on_step=stop)
    resumed = fit(data, None, None, cfg, checkpoint=ckpt, checkpoint_every=10)
    assert resumed.resumed_from == 70
    assert np.allclose(resumed.M_inv, whole.M_inv, atol=1e-6)
    other = fit(
        data, None, None, DistillConfig(**{**FAST, "outer": 2, "inner": 50, "gamma": 5.0}), checkpoint=ckpt
    )
    assert other.resumed_from == 0  # a checkpoint of other settings is not reused


def test_ablation_switches_change_what_is_fitted(flip):
    data = standardize(transition_pairs(flip.steps))
    n = data.n
    prior = np.zeros((n, n))
    prior[1, 0] = prior[2, 1] = 0.4
    small = {**FAST, "outer": 1, "inner": 30}
    static = fit(data, prior, np.abs(prior), DistillConfig(**small, emd=False))
    assert static.model.net is None
    hard = fit(data, prior, np.abs(prior), DistillConfig(**small, prior="hard"))
    assert np.all(hard.M_inv[prior == 0] == 0)
    no_dag = fit(data, prior, np.abs(prior), DistillConfig(**small, dag=False))
    assert no_dag.history[0]["lambda"] == 0 and no_dag.history[0]["rho"] == 0
    with pytest.raises(InputError, match="hard-mask"):
        fit(data, None, None, DistillConfig(**small, prior="hard"))
    with pytest.raises(InputError, match="prior mode"):
        DistillConfig(prior="strict")  # type: ignore[arg-type]


def test_strong_soft_prior_pulls_m_inv_onto_confident_entries(flip):
    data = standardize(transition_pairs(flip.steps))
    n = data.n
    prior = np.zeros((n, n))
    prior[0, 1] = 0.9
    conf = np.zeros((n, n))
    conf[0, 1] = 1.0
    small = {**FAST, "outer": 1, "inner": 150, "dag": False}
    free = fit(data, None, None, DistillConfig(**small))
    held = fit(data, prior, conf, DistillConfig(**small, gamma=50.0))
    assert abs(held.M_inv[0, 1] - 0.9) < abs(free.M_inv[0, 1] - 0.9)
    assert held.M_inv[0, 1] == pytest.approx(0.9, abs=0.1)


def test_distill_tables_writes_a_consistent_artifact(flip):
    out = distill_tables(flip.steps, flip.macro, DistillConfig(**FAST))
    a = out.artifact
    assert a.variables == flip.truth.variables and a.score == "score"
    assert a.hyperparameters["prior_provider"] == "intervention" and a.hyperparameters["gamma"] == 1.0
    assert a.metrics["h"] == pytest.approx(out.fit.h) and a.metrics["history"]
    graph = CausalGraph(a)
    assert graph.tau == pytest.approx(a.metrics["tau"])
    assert np.array_equal(a.matrix("edge_score"), out.scores[DEFAULT_EDGE_SCORE])
    cls = graph.classify()
    assert sorted(cls.valid + cls.spurious) == sorted(flip.truth.variables[:-1])
