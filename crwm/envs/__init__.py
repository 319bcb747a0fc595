"""Task adapters on real simulators, registered by task id.

An adapter turns one simulator task into what the rest of crwm needs:

    adapter = get_adapter("FetchPush-v4")
    adapter.spec                        # the registered TaskSpec (crwm/data/tasks.json)
    env = adapter.make_env(seed=0)                     # native reward
    env = adapter.make_env(seed=0, weights={...})      # r = sum_i w_i * sense_i * component_i
    env = adapter.make_env(seed=0, reward_fn=compute_reward)  # generated reward code
    policy_obs, info = env.reset(seed=0)
    policy_obs, reward, terminated, truncated, info = env.step(action)

`env` is a gymnasium env whose observation is the flat vector the policy sees. Every `info` of a
reset or step carries
    info["obs"]         privileged observations, keyed exactly by `spec.observation_space`
                        names, each an array of that per-step shape (no batch dimension);
    info["components"]  {component: float} for every `spec.components` entry, reduced to the
                        scalar structural variable by the pool's node_value rule;
    info["success"]     bool;  info["score"]  float in [0, 1] (1 on success, else task progress);
    info["reward_terms"] the signed weighted terms (only with `weights`).
`reward_fn` follows the reward contract (`compute_reward(**obs)` or `compute_reward(obs)`, values
with a leading batch dimension of 1, returning `(total, components)`).

The same quantities are available without stepping through the wrapper:
    adapter.observations(env, action, prev_action) -> dict[str, np.ndarray]
    adapter.component_values(obs) -> dict[str, float]
    adapter.success(obs) -> bool
    adapter.score(obs, initial_obs) -> float
where `env` is any env made by `make_env` (or its base env) and `initial_obs` the episode's first
privileged observation. To record trajectories (e.g. of a scripted controller) as a step table:

    from crwm.rl import rollout
    rolls = rollout(env, lambda policy_obs, info: controller(info["obs"]), episodes=10, seed=0)
    table = rolls.step_table(task="FetchPush-v4", run_id="scripted")

Components computed from simulator state include spurious and gameable ones on purpose (object
and joint velocities, gripper opening, height without grasp).
"""

from __future__ import annotations

from crwm.envs.base import ComponentRewardEnv, Observations, TaskAdapter
from crwm.envs.fetch import FetchLift, FetchPickAndPlace, FetchPush, FetchReach, FetchSlide
from crwm.envs.mujoco import Pusher, Reacher
from crwm.errors import InputError

ADAPTERS: dict[str, type[TaskAdapter]] = {
    cls.task_id: cls for cls in (FetchReach, FetchPush, FetchPickAndPlace, FetchSlide, FetchLift, Reacher, Pusher)
}


def adapter_ids() -> list[str]:
    """The task ids that have an adapter, in registration order."""
    return list(ADAPTERS)


def get_adapter(task_id: str) -> TaskAdapter:
    """A fresh adapter for a registered task; the error lists the ids there are."""
    if task_id not in ADAPTERS:
        raise InputError(
            f"no simulator adapter for task {task_id!r}; tasks with adapters: {', '.join(ADAPTERS)} "
            "(`crwm collect tasks` lists them with their components)."
        )
    return ADAPTERS[task_id]()


__all__ = ["ADAPTERS", "ComponentRewardEnv", "Observations", "TaskAdapter", "adapter_ids", "get_adapter"]
