"""The task and reward contract: what a task offers a reward, and how reward code is called."""

from __future__ import annotations

import inspect
import json
from collections.abc import Callable, Mapping
from functools import lru_cache
from importlib import resources
from typing import Any

import numpy as np
from pydantic import BaseModel, Field, field_validator

from crwm.errors import InputError

REWARD_FUNCTION = "compute_reward"


class TaskSpec(BaseModel):
    """A task as the reward designer sees it.

    `observation_space` maps each observation name to its per-step shape (no batch dimension);
    `components` lists the pool components the task's adapter can compute; `component_sources`
    optionally maps a component to the observation key that carries it.
    """

    id: str = Field(pattern=r"^[A-Za-z][A-Za-z0-9_\-./]*$")
    description: str
    observation_space: dict[str, list[int]]
    components: list[str]
    success_key: str = "success"
    component_sources: dict[str, str] = Field(default_factory=dict)

    @field_validator("observation_space")
    @classmethod
    def _shapes(cls, v: dict[str, list[int]]) -> dict[str, list[int]]:
        for name, shape in v.items():
            if not name.isidentifier():
                raise ValueError(f"observation name {name!r} is not a Python identifier; rename it.")
            if any(int(s) <= 0 for s in shape):
                raise ValueError(f"observation {name!r} has shape {shape}; every dimension must be positive.")
        return v


def parse_observation_space(space: Mapping[str, Any]) -> dict[str, list[int]]:
    """Accept `{name: [3]}`, `{name: 3}`, `{name: []}` (scalar) and return `{name: [dims]}`."""
    out: dict[str, list[int]] = {}
    for name, shape in space.items():
        if not isinstance(name, str) or not name.isidentifier():
            raise InputError(f"observation_space key {name!r} is not a Python identifier; rename it.")
        if isinstance(shape, int):
            dims = [shape]
        elif isinstance(shape, (list, tuple)) and all(isinstance(s, int) for s in shape):
            dims = list(shape) or [1]
        else:
            raise InputError(
                f"observation_space[{name!r}] = {shape!r} is not a shape; give a list of positive ints, e.g. [3]."
            )
        if any(d <= 0 for d in dims):
            raise InputError(f"observation_space[{name!r}] = {shape!r} has a non-positive dimension.")
        out[name] = dims
    return out


def reward_parameters(fn: Callable[..., Any]) -> tuple[list[str], bool]:
    """The observation names a reward function asks for, and whether it takes one `obs` dict instead."""
    params = [
        p
        for p in inspect.signature(fn).parameters.values()
        if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY, p.POSITIONAL_ONLY)
    ]
    names = [p.name for p in params]
    return names, names == ["obs"]


def call_reward(fn: Callable[..., Any], obs: Mapping[str, Any]) -> tuple[Any, dict[str, Any]]:
    """Call reward code by the contract: `compute_reward(**obs)` or `compute_reward(obs)`.

    Each value of `obs` carries a leading batch dimension. The function must return
    `(total, components)` with `components` a dict of per-term arrays.
    """
    names, takes_dict = reward_parameters(fn)
    if takes_dict:
        out = fn(dict(obs))
    else:
        missing = [n for n in names if n not in obs]
        if missing:
            raise InputError(
                f"compute_reward asks for {missing}, which the observations do not have "
                f"(available: {sorted(obs)}); use only observation names of the task."
            )
        out = fn(**{n: obs[n] for n in names})
    return check_reward_output(out)


def check_reward_output(out: Any) -> tuple[Any, dict[str, Any]]:
    """Check the `(total, components)` return shape of the reward contract."""
    if not (isinstance(out, tuple) and len(out) == 2 and isinstance(out[1], dict)):
        raise InputError(
            "compute_reward must return a tuple (total, components) where components is a dict "
            f"of named reward terms; it returned {type(out).__name__}."
        )
    return out[0], out[1]


def sample_observations(space: Mapping[str, list[int]], batch: int = 8, seed: int = 0) -> dict[str, np.ndarray]:
    """Random observations with a leading batch dimension, for contract checks."""
    rng = np.random.default_rng(seed)
    return {k: rng.normal(size=(batch, *shape)).astype(np.float64) for k, shape in space.items()}


@lru_cache(maxsize=1)
def _registered() -> dict[str, TaskSpec]:
    text = resources.files("crwm").joinpath("data/tasks.json").read_text()
    specs = [TaskSpec.model_validate(t) for t in json.loads(text)["tasks"]]
    return {s.id: s for s in specs}


def list_tasks() -> list[TaskSpec]:
    """Every task registered with the package."""
    return list(_registered().values())


def get_task(task_id: str) -> TaskSpec:
    """A registered task by id; the error lists the ids there are."""
    tasks = _registered()
    if task_id not in tasks:
        raise InputError(f"unknown task {task_id!r}; registered tasks: {', '.join(sorted(tasks))}.")
    return tasks[task_id]
