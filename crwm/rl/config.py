"""Per-task training settings: PPO hyper-parameters, vector env count, evaluation and fitness rule."""

from __future__ import annotations

import json
from collections.abc import Mapping
from importlib import resources
from typing import Any, Literal

from pydantic import BaseModel, Field, ValidationError

from crwm.errors import InputError

PPO_KEYS = (
    "n_steps",
    "batch_size",
    "n_epochs",
    "learning_rate",
    "gamma",
    "gae_lambda",
    "clip_range",
    "ent_coef",
    "vf_coef",
    "max_grad_norm",
    "net_arch",
)


class TaskConfig(BaseModel):
    """Settings shipped in crwm/envs/configs/<task id>.json.

    `fitness` "success": success rate at the episode's last step; "progress": mean score at the last
    step (1 on success, else task progress), for budgets where the success rate has no spread.
    """

    steps: int = Field(gt=0, description="Default PPO training steps per run.")
    n_envs: int = Field(gt=0)
    eval_episodes: int = Field(gt=0)
    fitness: Literal["success", "progress"]
    normalize_observation: bool = True
    normalize_reward: bool = True
    ppo: dict[str, Any]


def load_task_config(task_id: str) -> TaskConfig:
    """The packaged config of a task; the error names the file to add."""
    path = resources.files("crwm").joinpath(f"envs/configs/{task_id}.json")
    if not path.is_file():
        raise InputError(f"task {task_id!r} has no training config; add crwm/envs/configs/{task_id}.json.")
    try:
        return TaskConfig.model_validate(json.loads(path.read_text()))
    except (json.JSONDecodeError, ValidationError) as e:
        raise InputError(f"crwm/envs/configs/{task_id}.json is malformed ({e}); fix the file.") from None


def parse_overrides(items: list[str] | None) -> dict[str, Any]:
    """`["n_steps=64", "learning_rate=1e-3"]` -> {"n_steps": 64, "learning_rate": 0.001} (values as JSON)."""
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or key not in PPO_KEYS:
            raise InputError(f"PPO override {item!r} is not KEY=VALUE with KEY one of {', '.join(PPO_KEYS)}.")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            raise InputError(
                f"PPO override {item!r}: {value!r} is not a JSON value (e.g. 64, 0.001, [64,64])."
            ) from None
    return out


def with_overrides(config: TaskConfig, overrides: Mapping[str, Any]) -> TaskConfig:
    return config.model_copy(update={"ppo": {**config.ppo, **overrides}})
