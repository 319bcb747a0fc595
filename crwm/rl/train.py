"""One do-intervention: PPO trained on r = sum_i w_i * sense_i * component_i, then evaluated."""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from crwm.envs import get_adapter
from crwm.rl.config import TaskConfig, load_task_config, with_overrides
from crwm.rl.evaluate import Rollouts, rollout

EVAL_SEED_OFFSET = 1_000_003  # evaluation episodes never reuse a training reset seed


@dataclass
class RunOutcome:
    """What one training run yields: the macro row's numbers and the micro rows."""

    fitness: float
    summaries: dict[str, float]
    rollouts: Rollouts
    train_steps: int
    train_seconds: float
    eval_seconds: float


def train_policy(
    task_id: str,
    weights: Mapping[str, float],
    seed: int,
    steps: int,
    config: TaskConfig,
    tensorboard_dir: str | Path | None = None,
    run_name: str = "run",
) -> tuple[Any, Any]:
    """Train SB3 PPO on the weighted reward; returns (model, VecNormalize or None). One torch thread."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor, VecNormalize

    torch.set_num_threads(1)
    adapter = get_adapter(task_id)
    venv: Any = VecMonitor(DummyVecEnv([lambda: adapter.make_env(weights=weights) for _ in range(config.n_envs)]))
    norm = None
    ppo = dict(config.ppo)
    net_arch = ppo.pop("net_arch", [64, 64])
    if config.normalize_observation or config.normalize_reward:
        norm = VecNormalize(
            venv,
            norm_obs=config.normalize_observation,
            norm_reward=config.normalize_reward,
            gamma=ppo.get("gamma", 0.99),
        )
        venv = norm
    model = PPO(
        "MlpPolicy",
        venv,
        seed=seed,
        device="cpu",
        verbose=0,
        policy_kwargs={"net_arch": net_arch},
        tensorboard_log=str(tensorboard_dir) if tensorboard_dir else None,
        **ppo,
    )
    model.learn(total_timesteps=steps, tb_log_name=run_name, progress_bar=False)
    venv.close()
    return model, norm


def train_and_evaluate(
    task_id: str,
    weights: Mapping[str, float],
    seed: int,
    steps: int | None = None,
    eval_episodes: int | None = None,
    ppo_overrides: Mapping[str, Any] | None = None,
    tensorboard_dir: str | Path | None = None,
    run_name: str = "run",
) -> RunOutcome:
    """Train on the intervention's weights, then roll out deterministic evaluation episodes."""
    config = with_overrides(load_task_config(task_id), ppo_overrides or {})
    steps = steps or config.steps
    import stable_baselines3  # noqa: F401  (import time is not training time)

    t0 = time.perf_counter()
    model, norm = train_policy(task_id, weights, seed, steps, config, tensorboard_dir, run_name)
    t1 = time.perf_counter()

    def policy(obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        x = norm.normalize_obs(obs[None]) if norm is not None else obs[None]
        action, _ = model.predict(x, deterministic=True)
        return np.asarray(action[0])

    env = get_adapter(task_id).make_env(weights=weights)
    rolls = rollout(env, policy, eval_episodes or config.eval_episodes, seed + EVAL_SEED_OFFSET)
    env.close()
    return RunOutcome(
        fitness=rolls.fitness(config.fitness),
        summaries=rolls.summaries(),
        rollouts=rolls,
        train_steps=int(model.num_timesteps),
        train_seconds=t1 - t0,
        eval_seconds=time.perf_counter() - t1,
    )
