"""Evaluation episodes of a trained policy: fitness, run-level summaries and per-step rollout rows."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pyarrow as pa

from crwm.dataset import make_step_table
from crwm.envs.base import ComponentRewardEnv

# policy(policy_obs, info) -> action; scripted controllers read info["obs"], the privileged observations.
Policy = Callable[[np.ndarray, dict[str, Any]], np.ndarray]


@dataclass
class Rollouts:
    """Per-step records of evaluation episodes; t = 0 is the state after reset.

    episode, t: (n,) ints; observations: {name: (n, *shape)}; variables: {component: (n,)};
    score: (n,) in [0, 1]; success: (n,) bool; final_score, final_success: one per episode.
    """

    episode: list[int] = field(default_factory=list)
    t: list[int] = field(default_factory=list)
    observations: dict[str, list[np.ndarray]] = field(default_factory=dict)
    variables: dict[str, list[float]] = field(default_factory=dict)
    score: list[float] = field(default_factory=list)
    success: list[bool] = field(default_factory=list)
    final_score: list[float] = field(default_factory=list)
    final_success: list[bool] = field(default_factory=list)

    def add(self, episode: int, t: int, info: dict[str, Any]) -> None:
        self.episode.append(episode)
        self.t.append(t)
        for k, v in info["obs"].items():
            self.observations.setdefault(k, []).append(np.asarray(v, dtype=np.float64))
        for k, v in info["components"].items():
            self.variables.setdefault(k, []).append(float(v))
        self.score.append(float(info["score"]))
        self.success.append(bool(info["success"]))

    def fitness(self, rule: str) -> float:
        """Success rate ("success") or mean final score ("progress") over the episodes, in [0, 1]."""
        values = self.final_success if rule == "success" else self.final_score
        return float(np.mean(values)) if values else 0.0

    def step_table(self, task: str, run_id: str) -> pa.Table:
        """These rollouts as a step table (crwm.dataset), observations included."""
        n = len(self.t)
        return make_step_table(
            task=[task] * n,
            run_id=[run_id] * n,
            episode=self.episode,
            t=self.t,
            variables={k: np.asarray(v) for k, v in self.variables.items()},
            score=self.score,
            success=self.success,
            observations={k: np.stack(v) for k, v in self.observations.items()},
        )

    def summaries(self) -> dict[str, float]:
        """Mean of every structural variable over all evaluation steps."""
        return {k: float(np.mean(v)) for k, v in self.variables.items()}


def rollout(env: ComponentRewardEnv, policy: Policy, episodes: int, seed: int) -> Rollouts:
    """Run `episodes` episodes with reset seeds seed, seed+1, ...; `policy(obs, info)` gives the action."""
    out = Rollouts()
    for ep in range(episodes):
        obs, info = env.reset(seed=seed + ep)
        out.add(ep, 0, info)
        t, done = 0, False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy(obs, info))
            t += 1
            out.add(ep, t, info)
            done = terminated or truncated
        out.final_score.append(float(info["score"]))
        out.final_success.append(bool(info["success"]))
    return out
