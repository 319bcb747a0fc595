"""Do-interventions on the reward weights: N seeded weight vectors per task and reward spec."""

from __future__ import annotations

import hashlib
import zlib
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from crwm.errors import InputError
from crwm.task import get_task


def spec_id_of(components: Sequence[str]) -> str:
    """A short stable id of a reward spec (the ordered component list): `k<count>-<sha1 prefix>`."""
    digest = hashlib.sha1(",".join(components).encode()).hexdigest()[:8]
    return f"k{len(components)}-{digest}"


@dataclass(frozen=True)
class Intervention:
    """One RL run: reward = sum_i w_i * sense_i * component_i on `task`, trained with `seed`."""

    task: str
    spec_id: str
    run_id: str
    seed: int
    weights: dict[str, float]
    w_low: float
    w_high: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Intervention:
        return cls(**{**d, "weights": {k: float(v) for k, v in d["weights"].items()}})


def sample_interventions(
    tasks: Sequence[str], n_configs: int, seed: int = 0, w_low: float = 0.0, w_high: float = 1.0
) -> list[Intervention]:
    """`n_configs` weight vectors per task, uniform on [w_low, w_high] over the task's components.

    Each task draws from its own stream (seed, crc32(task)), so adding a task never changes the
    weights or seeds of another.
    """
    if n_configs <= 0:
        raise InputError(f"n_configs = {n_configs}; give at least 1 weight vector per task.")
    if not w_low < w_high:
        raise InputError(f"weight range [{w_low}, {w_high}] is empty; give w_low < w_high.")
    if len(set(tasks)) != len(tasks):
        raise InputError(f"tasks {list(tasks)} name a task twice; list each task once.")
    out: list[Intervention] = []
    for task in tasks:
        components = get_task(task).components
        spec_id = spec_id_of(components)
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(zlib.crc32(task.encode()),)))
        W = rng.uniform(w_low, w_high, size=(n_configs, len(components)))
        seeds = rng.integers(0, 2**31 - 1, size=n_configs)
        for i in range(n_configs):
            out.append(
                Intervention(
                    task=task,
                    spec_id=spec_id,
                    run_id=f"{task}.{spec_id}.{i:03d}",
                    seed=int(seeds[i]),
                    weights={c: float(w) for c, w in zip(components, W[i], strict=True)},
                    w_low=w_low,
                    w_high=w_high,
                )
            )
    return out
