"""The global pool of atomic reward components, shipped as package data."""

from __future__ import annotations

import json
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, Field, ValidationError

from crwm.errors import InputError

Category = Literal[
    "spatial_relation",
    "contact",
    "grasp",
    "stability",
    "velocity",
    "orientation",
    "task_progress",
    "penalty_regularization",
]
CATEGORIES: tuple[str, ...] = Category.__args__  # type: ignore[attr-defined]

NodeValue = Literal["value", "norm", "indicator"]


class Component(BaseModel):
    """One atomic reward component: a physical quantity a reward can be built from."""

    name: str = Field(pattern=r"^[a-z][a-z0-9_]*$")
    description: str
    category: Category
    shape: list[int] = Field(min_length=1, description="Per-step shape, without the batch dimension.")
    node_value: NodeValue = Field(
        description="How a per-step value reduces to the scalar structural variable: the value itself, "
        "its Euclidean norm over the last axis, or an indicator (value > 0.5)."
    )
    sense: Literal["reward", "cost"] = Field(description="Whether larger values are better (reward) or worse.")
    aliases: list[str] = Field(default_factory=list)


class Pool(BaseModel):
    """An ordered, name-unique collection of components."""

    version: int = 1
    components: list[Component]

    def model_post_init(self, __context: object) -> None:
        seen: set[str] = set()
        for c in self.components:
            if c.name in seen:
                raise InputError(f"pool: component {c.name!r} appears twice; keep one entry per name.")
            seen.add(c.name)

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.components]

    def get(self, name: str) -> Component:
        for c in self.components:
            if c.name == name:
                return c
        raise InputError(
            f"component {name!r} is not in the pool; run `crwm components list` for the names, "
            f"or `crwm components normalize {name}` to map a task-specific name."
        )

    def __contains__(self, name: object) -> bool:
        return any(c.name == name for c in self.components)

    def by_category(self, category: str) -> list[Component]:
        if category not in CATEGORIES:
            raise InputError(f"unknown category {category!r}; choose one of: {', '.join(CATEGORIES)}.")
        return [c for c in self.components if c.category == category]


def node_value(component: Component, values: object) -> object:
    """Reduce per-step component values, shape (..., *component.shape), to the scalar variable, shape (...)."""
    import numpy as np

    x = np.asarray(values, dtype=np.float64)
    if component.node_value == "norm":
        return np.linalg.norm(x, axis=-1)
    x = x[..., 0] if x.ndim >= 1 and x.shape[-1] == 1 else x
    if component.node_value == "indicator":
        return (x > 0.5).astype(np.float64)
    return x


def load_pool(path: str | Path | None = None) -> Pool:
    """Load a pool from a JSON file, or the packaged default when `path` is None."""
    if path is None:
        return _default_pool()
    p = Path(path)
    try:
        raw = json.loads(p.read_text())
    except FileNotFoundError:
        raise InputError(f"pool file {str(p)!r} does not exist; pass an existing JSON pool file.") from None
    except json.JSONDecodeError as e:
        raise InputError(f"pool file {str(p)!r} is not valid JSON ({e}); fix the file.") from None
    try:
        return Pool.model_validate(raw)
    except ValidationError as e:
        raise InputError(f"pool file {str(p)!r} does not follow the pool schema: {e}") from None


@lru_cache(maxsize=1)
def _default_pool() -> Pool:
    text = resources.files("crwm").joinpath("data/pool.json").read_text()
    return Pool.model_validate(json.loads(text))
