"""The adapter protocol: a task's privileged observations, its reward components, success and score."""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from crwm.pool import Component, Pool, load_pool, node_value
from crwm.task import TaskSpec, call_reward, get_task

Observations = dict[str, np.ndarray]


def norm(v: np.ndarray) -> float:
    """Euclidean norm of a small vector (np.linalg.norm costs ~15 us per call, this ~1 us)."""
    return math.sqrt(float(np.dot(v, v)))


def fraction_closed(d: float, d0: float) -> float:
    """How much of the initial distance d0 has been closed, in [0, 1]."""
    return min(max(1.0 - d / max(d0, 1e-6), 0.0), 1.0)


def _reduce(component: Component, value: Any) -> float:
    """crwm.pool.node_value for one step, with a fast path for Python floats (most components)."""
    if isinstance(value, float):
        if component.node_value == "indicator":
            return float(value > 0.5)
        return abs(value) if component.node_value == "norm" else value
    return float(node_value(component, value))  # type: ignore[arg-type]


class TaskAdapter(ABC):
    """One task on one simulator: what a reward can see, and how the task is judged.

    Subclasses set `task_id` and `env_id` and implement `_make_base_env`, `observations`,
    `raw_components`, `success` and `progress`. Everything is computed from the privileged
    simulator state, never from the policy's own observation vector.
    """

    task_id: str = ""
    env_id: str = ""

    def __init__(self, pool: Pool | None = None) -> None:
        self.spec: TaskSpec = get_task(self.task_id)
        self.pool = pool or load_pool()
        self._components = [self.pool.get(c) for c in self.spec.components]

    # --- what subclasses provide -------------------------------------------------------------
    @abstractmethod
    def _make_base_env(self) -> gym.Env:
        raise NotImplementedError

    def on_reset(self, env: gym.Env, raw_obs: Any) -> Any:
        """Hook run after each reset, before the first observation is read; may move the goal and
        return the base observation rebuilt from the new state."""
        return raw_obs

    def policy_observation(self, raw_obs: Any) -> np.ndarray:
        """The vector the policy sees, from the base env's own observation."""
        return np.asarray(raw_obs, dtype=np.float32)

    @abstractmethod
    def observations(
        self, env: gym.Env, action: np.ndarray | None = None, prev_action: np.ndarray | None = None
    ) -> Observations:
        """Privileged observations keyed exactly by `spec.observation_space`, each of its per-step shape."""
        raise NotImplementedError

    @abstractmethod
    def raw_components(self, obs: Mapping[str, np.ndarray]) -> dict[str, Any]:
        """Per-step component values before the pool's node_value reduction."""
        raise NotImplementedError

    @abstractmethod
    def success(self, obs: Mapping[str, np.ndarray]) -> bool:
        raise NotImplementedError

    @abstractmethod
    def progress(self, obs: Mapping[str, np.ndarray], initial: Mapping[str, np.ndarray]) -> float:
        """Task progress in [0, 1] of `obs` relative to the episode's first observation."""
        raise NotImplementedError

    # --- shared behaviour --------------------------------------------------------------------
    def component_values(self, obs: Mapping[str, np.ndarray]) -> dict[str, float]:
        """Each spec component as the scalar structural variable (the pool's node_value rule)."""
        raw = self.raw_components(obs)
        return {c.name: _reduce(c, raw[c.name]) for c in self._components}

    def score(self, obs: Mapping[str, np.ndarray], initial: Mapping[str, np.ndarray]) -> float:
        """The per-step score variable: 1 on success, else the task progress."""
        return 1.0 if self.success(obs) else min(max(float(self.progress(obs, initial)), 0.0), 1.0)

    def senses(self) -> dict[str, float]:
        """+1 for components where larger is better, -1 for costs."""
        return {c: (1.0 if self.pool.get(c).sense == "reward" else -1.0) for c in self.spec.components}

    def make_env(
        self,
        seed: int | None = None,
        reward_fn: Callable[..., Any] | None = None,
        weights: Mapping[str, float] | None = None,
    ) -> ComponentRewardEnv:
        """A gymnasium env on the task, rewarded by `reward_fn`, by the weighted components, or natively."""
        env = ComponentRewardEnv(self._make_base_env(), self, reward_fn=reward_fn, weights=weights)
        if seed is not None:
            env.reset(seed=seed)
            env.action_space.seed(seed)
        return env


def _batched(obs: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {k: np.asarray(v, dtype=np.float64)[None, ...] for k, v in obs.items()}


class ComponentRewardEnv(gym.Wrapper):
    """Wraps a task's base env: the policy sees a flat vector, the reward is built from components.

    `info` of every reset and step carries `obs` (privileged observations), `components` (scalar
    component values), `success` (bool) and `score` (float in [0, 1]); with weights, `reward_terms`
    holds each signed weighted term.
    """

    def __init__(
        self,
        env: gym.Env,
        adapter: TaskAdapter,
        reward_fn: Callable[..., Any] | None = None,
        weights: Mapping[str, float] | None = None,
    ) -> None:
        super().__init__(env)
        if reward_fn is not None and weights is not None:
            raise ValueError("give either reward_fn or weights, not both")
        self.adapter = adapter
        self.reward_fn = reward_fn
        self.weights = dict(weights) if weights is not None else None
        if self.weights is not None:
            unknown = sorted(set(self.weights) - set(adapter.spec.components))
            if unknown:
                from crwm.errors import InputError

                raise InputError(
                    f"weights name {unknown}, which task {adapter.task_id!r} does not compute; "
                    f"use its components: {adapter.spec.components}."
                )
        self._sense = adapter.senses()
        self._initial: Observations = {}
        self._action_shape = tuple(env.action_space.shape or ())
        self._prev_action = np.zeros(self._action_shape, dtype=np.float64)
        probe = adapter.policy_observation(env.observation_space.sample())
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=probe.shape, dtype=np.float32)

    def _info(self, obs: Observations) -> dict[str, Any]:
        return {
            "obs": obs,
            "components": self.adapter.component_values(obs),
            "success": self.adapter.success(obs),
            "score": self.adapter.score(obs, self._initial),
        }

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):  # type: ignore[override]
        raw, info = self.env.reset(seed=seed, options=options)
        raw = self.adapter.on_reset(self.env, raw)
        self._prev_action = np.zeros(self._action_shape, dtype=np.float64)
        obs = self.adapter.observations(self.env, self._prev_action, self._prev_action)
        self._initial = obs
        info = {**info, **self._info(obs)}
        return self.adapter.policy_observation(raw), info

    def step(self, action: np.ndarray):  # type: ignore[override]
        action = np.asarray(action, dtype=np.float64)
        raw, native, terminated, truncated, info = self.env.step(action)
        obs = self.adapter.observations(self.env, action, self._prev_action)
        self._prev_action = action.copy()
        extra = self._info(obs)
        if self.reward_fn is not None:
            total, _ = call_reward(self.reward_fn, _batched(obs))
            reward = float(np.asarray(total, dtype=np.float64).reshape(-1)[0])
        elif self.weights is not None:
            terms = {c: self._sense[c] * w * extra["components"][c] for c, w in self.weights.items()}
            extra["reward_terms"] = terms
            reward = float(sum(terms.values()))
        else:
            reward = float(native)
        return self.adapter.policy_observation(raw), reward, terminated, truncated, {**info, **extra}
