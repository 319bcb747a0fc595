"""Evaluation episodes of a trained policy: fitness, run-level summaries and per-step rollout rows."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from crwm.envs.base import ComponentRewardEnv

Policy = Callable[[np.ndarray], np.ndarray]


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

    def add(self, episode: int, t: int, info: dict) -> None:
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

    def summaries(self) -> dict[str, float]:
        """Mean of every structural variable over all evaluation steps."""
        return {k: float(np.mean(v)) for k, v in self.variables.items()}


def rollout(env: ComponentRewardEnv, policy: Policy, episodes: int, seed: int) -> Rollouts:
    """Run `episodes` episodes with reset seeds seed, seed+1, ...; `policy` maps a policy obs to an action."""
    out = Rollouts()
    for ep in range(episodes):
        obs, info = env.reset(seed=seed + ep)
        out.add(ep, 0, info)
        t, done = 0, False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy(obs))
            t += 1
            out.add(ep, t, info)
            done = terminated or truncated
        out.final_score.append(float(info["score"]))
        out.final_success.append(bool(info["success"]))
    return out
