"""Prior providers: intervention regressions, M_prior / M_conf, plug-in loading and the provider registry."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.metrics import roc_auc_score

from crwm.dataset import make_macro_table
from crwm.distill.generator import generate, random_ground_truth
from crwm.errors import InputError
from crwm.prior import PriorContext, RawPrior, candidate_mask, get_provider, register_provider, to_prior


@pytest.fixture(scope="module")
def world():
    gt = random_ground_truth(8, "none", seed=3, n_tasks=3)
    return generate(gt, T=1500, seed=3, runs_per_task=40)


def test_intervention_prior_ranks_true_edges_above_non_edges(world):
    raw = get_provider("intervention").estimate(world.macro, world.truth.variables, PriorContext(seed=0))
    cand = candidate_mask(world.truth.n)
    assert raw.M_raw.shape == (9, 9)
    assert np.all(raw.M_raw[:, -1] == 0) and np.all(np.diag(raw.M_raw) == 0)
    auroc = roc_auc_score(world.truth.edges[cand], np.abs(raw.M_raw[cand]))
    assert auroc > 0.85
    assert raw.support is not None and raw.support.min() >= 0 and raw.support.max() <= 1


def test_fitness_prior_only_fills_the_score_row(world):
    raw = get_provider("fitness").estimate(world.macro, world.truth.variables, PriorContext(seed=0))
    assert np.all(raw.M_raw[:-1] == 0)
    assert np.any(raw.M_raw[-1, :-1] != 0)
    # Spurious variables never reach score, so their total effect is small next to the strongest valid one.
    idx = {v: i for i, v in enumerate(world.truth.variables)}
    spur = max(abs(raw.M_raw[-1, idx[v]]) for v in world.truth.spurious)
    valid = max(abs(raw.M_raw[-1, idx[v]]) for v in world.truth.valid)
    assert spur < valid


def test_intervention_falls_back_to_fitness_without_summaries():
    t = make_macro_table(
        task=["a"] * 20,
        spec_id=["s"] * 20,
        run_id=[f"r{i}" for i in range(20)],
        seed=list(range(20)),
        weights={"x": list(np.linspace(0, 1, 20)), "y": list(np.linspace(1, 0, 20) ** 2)},
        fitness=list(np.linspace(0, 1, 20)),
    )
    raw = get_provider("intervention").estimate(t, ["x", "y", "score"], PriorContext(bootstrap=5))
    assert raw.M_raw[-1, 0] > 0.5
    assert any("no summary" in n for n in raw.notes)


def test_to_prior_keeps_signs_and_puts_edges_on_the_lag_scale():
    M = np.zeros((4, 4))
    M[1, 0], M[2, 1], M[3, 2], M[3, 0] = 2.0, -1.5, 0.05, 0.04
    raw = RawPrior(M, ["a", "b", "c", "score"], "test")
    prior, conf = to_prior(raw, scale=0.3, mode="sign")
    assert conf.max() == pytest.approx(1.0, abs=1e-6)
    assert prior[1, 0] == pytest.approx(0.3) and prior[2, 1] == pytest.approx(-0.3)
    assert prior[3, 2] == 0 and prior[3, 0] == 0
    rescaled, _ = to_prior(raw, scale=0.3, mode="raw")
    assert np.median(np.abs(rescaled[np.abs(rescaled) > 0.1])) == pytest.approx(0.3, rel=1e-3)
    with pytest.raises(InputError, match="sign"):
        to_prior(raw, 0.3, mode="bogus")  # type: ignore[arg-type]


def test_unknown_provider_and_missing_checkpoints_say_what_to_do(tmp_path):
    with pytest.raises(InputError, match="choose one of"):
        get_provider("gpt-prior")
    with pytest.raises(InputError, match="can be downloaded here"):
        get_provider("avici")
    with pytest.raises(InputError, match="does not exist"):
        get_provider(f"limix:{tmp_path / 'nowhere'}")
    with pytest.raises(InputError, match="crwm_adapter.py"):
        get_provider(f"cdfm:{tmp_path}").estimate(
            _macro_with_summaries(), ["x", "y", "score"], PriorContext()
        )


def _macro_with_summaries():
    rng = np.random.default_rng(0)
    w = rng.uniform(0, 1, 30)
    return make_macro_table(
        task=["a"] * 30,
        spec_id=["s"] * 30,
        run_id=[f"r{i}" for i in range(30)],
        seed=list(range(30)),
        weights={"x": list(w), "y": list(rng.uniform(0, 1, 30))},
        fitness=list(w),
        summaries={"x": list(w), "y": list(2 * w)},
    )


def test_checkpoint_adapter_output_is_transposed_to_our_convention(tmp_path):
    (tmp_path / "crwm_adapter.py").write_text(
        "import numpy as np\n"
        "def estimate(x, names):\n"
        "    g = np.zeros((len(names), len(names)))\n"
        "    g[0, 1] = 0.9  # x -> y in the peers' convention\n"
        "    return g\n"
    )
    raw = get_provider(f"limix:{tmp_path}").estimate(
        _macro_with_summaries(), ["x", "y", "score"], PriorContext()
    )
    assert raw.M_raw[1, 0] == pytest.approx(0.9) and raw.M_raw[0, 1] == 0


def test_a_registered_provider_gets_the_task_descriptions(world):
    seen = {}

    class Described:
        name = "described"

        def estimate(self, macro, variables, context):
            seen.update(context.descriptions)
            M = np.zeros((len(variables), len(variables)))
            M[-1, 0] = 1.0
            return RawPrior(M, list(variables), self.name)

    register_provider("described", lambda arg: Described())
    raw = get_provider("described").estimate(
        world.macro, world.truth.variables, PriorContext(descriptions={"task0": "push the cube"})
    )
    assert seen == {"task0": "push the cube"} and raw.M_raw[-1, 0] == 1.0
