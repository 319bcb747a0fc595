"""Task adapters on the real simulators: observation contract, components, reward, success."""

from __future__ import annotations

import numpy as np
import pytest

from crwm.dataset import validate_step_table
from crwm.envs import adapter_ids, get_adapter
from crwm.errors import InputError
from crwm.pool import load_pool, node_value
from crwm.rl import rollout
from crwm.task import get_task, list_tasks

pytest.importorskip("gymnasium_robotics")

# Components whose value a policy can drive up without solving the task.
GAMEABLE = {
    "object_velocity",
    "object_angular_velocity",
    "hand_velocity",
    "gripper_opening",
    "object_height",
    "joint_velocity",
    "action_rate",
}


def test_at_least_seven_tasks_registered_with_adapters() -> None:
    ids = adapter_ids()
    assert len(ids) >= 7
    assert {t.id for t in list_tasks()} >= set(ids)
    # Variants count only where the reward structure differs.
    structures = {tuple(get_task(t).components) for t in ids}
    assert len(structures) == len(ids)


@pytest.mark.parametrize("task_id", adapter_ids())
def test_observations_components_and_score_follow_the_spec(task_id: str) -> None:
    adapter = get_adapter(task_id)
    spec = adapter.spec
    pool = load_pool()
    assert all(c in pool for c in spec.components)
    assert set(spec.component_sources) <= set(spec.components)
    assert set(spec.component_sources.values()) <= set(spec.observation_space)
    assert GAMEABLE & set(spec.components), f"{task_id} has no spurious or gameable component"
    weights = {c: 0.5 for c in spec.components}
    env = adapter.make_env(seed=0, weights=weights)
    policy_obs, info = env.reset(seed=3)
    assert env.observation_space.contains(policy_obs)
    for _ in range(5):
        policy_obs, reward, _, _, info = env.step(env.action_space.sample())
        assert set(info["obs"]) == set(spec.observation_space)
        for name, shape in spec.observation_space.items():
            assert info["obs"][name].shape == tuple(shape), name
        assert list(info["components"]) == spec.components
        assert all(np.isfinite(v) for v in info["components"].values())
        assert 0.0 <= info["score"] <= 1.0
        # r = sum_i w_i * sense_i * component_i, with the pool's sense
        expected = sum((1 if pool.get(c).sense == "reward" else -1) * 0.5 * v for c, v in info["components"].items())
        assert reward == pytest.approx(expected)
        # the same values come from the adapter's functions on the recorded observations
        assert adapter.component_values(info["obs"]) == info["components"]
        for c, key in spec.component_sources.items():  # a source observation carries its component
            if pool.get(c).node_value == "norm":
                assert info["components"][c] == pytest.approx(float(node_value(pool.get(c), info["obs"][key])))
        raw = adapter.raw_components(info["obs"])
        for c in spec.components:  # the pool's node_value rule, whatever the fast path does
            assert info["components"][c] == pytest.approx(float(node_value(pool.get(c), raw[c])))
    env.close()


def test_generated_reward_code_runs_on_the_privileged_observations() -> None:
    adapter = get_adapter("FetchPush-v4")

    def compute_reward(object_pos, goal_pos, object_velp):
        dist = np.linalg.norm(object_pos - goal_pos, axis=-1)
        return -dist, {"dist": dist, "vel": np.linalg.norm(object_velp, axis=-1)}

    env = adapter.make_env(seed=0, reward_fn=compute_reward)
    env.reset(seed=0)
    _, reward, _, _, info = env.step(env.action_space.sample())
    assert reward == pytest.approx(-info["components"]["object_goal_distance"])


def lift_controller(obs: dict, t: int) -> np.ndarray:
    """Above the block, down, close the fingers, then up to the goal."""
    grip, block = obs["grip_pos"], obs["object_pos"]
    if t < 12:
        target, finger = block + [0, 0, 0.06], 1.0
    elif t < 22:
        target, finger = block + [0, 0, -0.005], 1.0
    elif t < 28:
        target, finger = grip, -1.0
    else:
        target, finger = obs["goal_pos"], -1.0
    return np.append(np.clip(10 * (target - grip), -1, 1), finger)


def test_scripted_grasp_lifts_the_block_and_records_a_step_table() -> None:
    adapter = get_adapter("FetchLift-v4")
    env = adapter.make_env(seed=0)
    _, info = env.reset(seed=1)
    assert np.allclose(info["obs"]["goal_pos"], info["obs"]["object_pos"] + [0, 0, 0.2])  # the variant's goal
    clock = iter(range(10**6))
    rolls = rollout(env, lambda _, info: lift_controller(info["obs"], next(clock) % 50), episodes=2, seed=1)
    table = rolls.step_table("FetchLift-v4", "scripted")
    validate_step_table(table)
    assert table.num_rows == 2 * 51
    grasped = np.array(table.column("var.is_grasped").to_pylist())
    assert grasped.max() == 1.0
    assert rolls.final_score[0] > 0.7 and rolls.variables["object_lifted"][50] == 1.0
    assert rolls.variables["object_height"][50] > 0.1
    env.close()


def test_reacher_success_and_progress_from_distances() -> None:
    adapter = get_adapter("Reacher-v5")
    near = {"fingertip_pos": np.array([0.1, 0.0, 0.01]), "target_pos": np.array([0.11, 0.0, 0.01])}
    far = {"fingertip_pos": np.array([0.2, 0.0, 0.01]), "target_pos": np.array([0.0, 0.0, 0.01])}
    assert adapter.success(near) and not adapter.success(far)
    half = {"fingertip_pos": np.array([0.1, 0.0, 0.01]), "target_pos": np.array([0.0, 0.0, 0.01])}
    assert adapter.score(half, far) == pytest.approx(0.5)


def test_unknown_task_and_unknown_weight_are_named() -> None:
    with pytest.raises(InputError, match="FetchReach-v4"):
        get_adapter("FetchReach-v9")
    with pytest.raises(InputError, match="object_velocity"):
        get_adapter("FetchReach-v4").make_env(weights={"object_velocity": 1.0})
