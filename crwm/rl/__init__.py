"""Reinforcement learning on task adapters: per-task PPO settings, training runs and evaluation."""

from __future__ import annotations

from crwm.rl.config import TaskConfig, load_task_config, parse_overrides
from crwm.rl.evaluate import Rollouts, rollout
from crwm.rl.train import RunOutcome, train_and_evaluate, train_policy

__all__ = [
    "RunOutcome",
    "Rollouts",
    "TaskConfig",
    "load_task_config",
    "parse_overrides",
    "rollout",
    "train_and_evaluate",
    "train_policy",
]
