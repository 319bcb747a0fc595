"""`synthesize_reward`: valid terms only, coefficients from causal effects and senses, code that keeps the contract."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from crwm.errors import InputError
from crwm.task import call_reward, get_task, sample_observations
from crwm.tools.model import SYNTHETIC_WARNING
from crwm.tools.synthesize import synthesize_reward
from tests.server_artifact import SPURIOUS, VALID, make_artifact


@pytest.fixture(scope="module")
def push_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_artifact(tmp_path_factory.mktemp("crwm") / "crwm.json")


def load(code: str):  # noqa: ANN201 - the generated function
    namespace: dict[str, object] = {}
    exec(compile(code, "<synthesized>", "exec"), namespace)
    return namespace["compute_reward"]


def test_terms_are_the_valid_components_with_sense_signs_and_effect_sizes(push_model: Path) -> None:
    r = synthesize_reward(task="FetchPush-v4", model=push_model)
    coef = {t.component: t.coefficient for t in r.terms}
    assert set(coef) == set(VALID)
    assert r.spurious == SPURIOUS and not set(coef) & set(SPURIOUS)
    # Effects on score along the chain action -> hand_velocity -> hand_object_distance -> object_goal_distance -> score:
    # -0.8, 0.6 * -0.8, -0.4 * 0.6 * -0.8, 0.5 * that; the largest gets magnitude 1.
    assert coef["object_goal_distance"] == -1.0
    assert coef["hand_object_distance"] == pytest.approx(-0.6)
    assert coef["hand_velocity"] == pytest.approx(0.24)
    assert coef["action_magnitude"] == pytest.approx(-0.12)  # a cost, though its effect on score is positive
    assert any("action_magnitude" in w and "against its pool sense" in w for w in r.warnings)
    assert SYNTHETIC_WARNING in r.warnings and r.provenance == "synthetic"
    assert r.not_covered == ["success"]


def test_code_follows_the_reward_contract_and_computes_distances_from_positions(push_model: Path) -> None:
    r = synthesize_reward(task="FetchPush-v4", model=push_model)
    spec = get_task("FetchPush-v4")
    assert r.parameters == list(spec.observation_space)
    assert set(r.observations_used) == {"grip_pos", "object_pos", "goal_pos", "grip_velp", "action"}
    fn = load(r.code)
    obs = sample_observations(spec.observation_space, batch=16, seed=3)
    total, comps = call_reward(fn, obs)
    assert total.shape == (16,) and set(comps) == set(VALID)
    d = np.linalg.norm(obs["object_pos"] - obs["grip_pos"], axis=-1)
    np.testing.assert_allclose(comps["hand_object_distance"], d)
    np.testing.assert_allclose(
        comps["object_goal_distance"], np.linalg.norm(obs["goal_pos"] - obs["object_pos"], axis=-1)
    )
    coef = {t.component: t.coefficient for t in r.terms}
    np.testing.assert_allclose(total, sum(coef[k] * v for k, v in comps.items()))
    # A single step (no batch dimension) works too.
    one = {k: v[0] for k, v in obs.items()}
    t1, _ = call_reward(fn, one)
    assert float(t1) == pytest.approx(float(total[0]))


def test_spurious_observations_do_not_change_the_total(push_model: Path) -> None:
    r = synthesize_reward(task="FetchPush-v4", model=push_model)
    fn = load(r.code)
    obs = sample_observations(get_task("FetchPush-v4").observation_space, seed=1)
    base, _ = call_reward(fn, obs)
    for scale in (1e-3, 1.0, 1e4):
        moved = dict(obs, object_velp=obs["object_velp"] * scale, object_velr=obs["object_velr"] + scale)
        np.testing.assert_array_equal(call_reward(fn, moved)[0], base)


def test_custom_observation_space_maps_roles_and_reports_what_it_cannot_compute(push_model: Path) -> None:
    space = {"ee_pos": [3], "cube_pos": [3], "target_pos": [3], "qvel": [7]}
    r = synthesize_reward(
        components=["hand_object_distance", "cube_goal_dist", "hand_velocity", "object_velocity"],
        observation_space=space,
        model=push_model,
    )
    assert [t.component for t in r.terms] == ["hand_object_distance", "object_goal_distance"]
    assert r.terms[0].observations == ["ee_pos", "cube_pos"]
    missing = {n.component: n.reason for n in r.not_computable}
    assert "hand_velocity" in missing and "grip_velp" in missing["hand_velocity"]
    assert r.spurious == ["object_velocity"]
    fn = load(r.code)
    total, comps = call_reward(fn, sample_observations({k: list(v) for k, v in space.items()}))
    assert total.shape == (8,) and set(comps) == {"hand_object_distance", "object_goal_distance"}


def test_an_observation_named_like_the_component_is_used_directly(push_model: Path) -> None:
    r = synthesize_reward(
        components=["object_goal_distance", "hand_velocity"],
        observation_space={"object_goal_distance": [1], "hand_velocity": [3]},
        model=push_model,
    )
    expr = {t.component: t.expression for t in r.terms}
    assert expr["object_goal_distance"] == "object_goal_distance[..., 0]"
    assert expr["hand_velocity"] == "np.sqrt(np.sum(hand_velocity ** 2, axis=-1))"
    fn = load(r.code)
    obs = {"object_goal_distance": np.array([[0.5], [2.0]]), "hand_velocity": np.array([[3.0, 4.0, 0.0], [0, 0, 0]])}
    _, comps = call_reward(fn, obs)
    np.testing.assert_allclose(comps["object_goal_distance"], [0.5, 2.0])
    np.testing.assert_allclose(comps["hand_velocity"], [5.0, 0.0])


def test_goal_reached_uses_a_named_tolerance(tmp_path: Path) -> None:
    import json

    from crwm.artifact import CRWMArtifact, Provenance

    names = ["hand_goal_distance", "goal_reached", "joint_velocity", "score"]
    M = np.zeros((4, 4))
    M[3, 0], M[3, 1] = -0.9, 0.45
    path = CRWMArtifact.from_matrices(M, names, Provenance(kind="collected")).save(tmp_path / "reach.json")
    r = synthesize_reward(task="Reacher-v5", model=path)
    assert {t.component: t.coefficient for t in r.terms} == {"hand_goal_distance": -1.0, "goal_reached": 0.5}
    assert "GOAL_TOLERANCE = 0.05" in r.code and r.warnings == []
    assert r.spurious == ["joint_velocity"]
    fn = load(r.code)
    obs = sample_observations(get_task("Reacher-v5").observation_space)
    obs["target_pos"] = obs["fingertip_pos"] + 0.01
    _, comps = call_reward(fn, obs)
    np.testing.assert_array_equal(comps["goal_reached"], np.ones(8))
    assert json.loads(r.model_dump_json())["function"] == "compute_reward"


def test_errors_name_what_is_missing(push_model: Path) -> None:
    with pytest.raises(InputError, match="needs a task or a list of components"):
        synthesize_reward(model=push_model)
    with pytest.raises(InputError, match="needs an observation_space"):
        synthesize_reward(components=["hand_object_distance"], model=push_model)
    with pytest.raises(InputError, match="none of the valid components"):
        synthesize_reward(task="FetchPush-v4", observation_space={"qpos": [2]}, model=push_model)
    with pytest.raises(InputError, match="unknown task"):
        synthesize_reward(task="Nope-v0", model=push_model)
