"""gymnasium MuJoCo tasks: Reacher-v5 (two-link arm) and Pusher-v5 (seven-joint arm and a cylinder)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from crwm.envs.base import Observations, TaskAdapter, fraction_closed, norm

REACHER_SUCCESS = 0.02  # fingertip within 2 cm of the target
REACHER_REGION = 0.05  # goal_reached: the coarser region around the target
PUSHER_SUCCESS = 0.05  # cylinder centre within 5 cm of the goal
REACH_SHARE = 0.2


def _linear_velocity(env: gym.Env, body: str) -> np.ndarray:
    """World-frame linear velocity (m/s) of a body's frame."""
    u: Any = env.unwrapped
    res = np.zeros(6)
    mujoco.mj_objectVelocity(u.model, u.data, mujoco.mjtObj.mjOBJ_BODY, u.model.body(body).id, res, 0)
    return res[3:].copy()


class MujocoAdapter(TaskAdapter):
    def _make_base_env(self) -> gym.Env:
        return gym.make(self.env_id)

    @staticmethod
    def _actions(n: int, action: np.ndarray | None, prev_action: np.ndarray | None) -> Observations:
        z = np.zeros(n)
        return {
            "action": np.asarray(action if action is not None else z, dtype=np.float64),
            "prev_action": np.asarray(prev_action if prev_action is not None else z, dtype=np.float64),
        }


class Reacher(MujocoAdapter):
    task_id = env_id = "Reacher-v5"

    def observations(
        self, env: gym.Env, action: np.ndarray | None = None, prev_action: np.ndarray | None = None
    ) -> Observations:
        u: Any = env.unwrapped
        return {
            "fingertip_pos": u.get_body_com("fingertip").copy(),
            "fingertip_velp": _linear_velocity(env, "fingertip"),
            "target_pos": u.get_body_com("target").copy(),
            "qpos": u.data.qpos[:2].copy(),
            "qvel": u.data.qvel[:2].copy(),
            **self._actions(2, action, prev_action),
        }

    def _distance(self, obs: Mapping[str, np.ndarray]) -> float:
        return norm(obs["fingertip_pos"] - obs["target_pos"])

    def raw_components(self, obs: Mapping[str, np.ndarray]) -> dict[str, Any]:
        d = self._distance(obs)
        return {
            "hand_goal_distance": d,
            "goal_reached": float(d < REACHER_REGION),
            "hand_velocity": obs["fingertip_velp"],
            "joint_velocity": obs["qvel"],
            "action_magnitude": obs["action"],
            "action_rate": obs["action"] - obs["prev_action"],
            "success": float(d < REACHER_SUCCESS),
        }

    def success(self, obs: Mapping[str, np.ndarray]) -> bool:
        return self._distance(obs) < REACHER_SUCCESS

    def progress(self, obs: Mapping[str, np.ndarray], initial: Mapping[str, np.ndarray]) -> float:
        return fraction_closed(self._distance(obs), self._distance(initial))


class Pusher(MujocoAdapter):
    task_id = env_id = "Pusher-v5"

    def observations(
        self, env: gym.Env, action: np.ndarray | None = None, prev_action: np.ndarray | None = None
    ) -> Observations:
        u: Any = env.unwrapped
        return {
            "tips_arm": u.get_body_com("tips_arm").copy(),
            "tips_velp": _linear_velocity(env, "tips_arm"),
            "object_pos": u.get_body_com("object").copy(),
            "object_velp": _linear_velocity(env, "object"),
            "goal_pos": u.get_body_com("goal").copy(),
            "qpos": u.data.qpos[:7].copy(),
            "qvel": u.data.qvel[:7].copy(),
            **self._actions(7, action, prev_action),
        }

    @staticmethod
    def _object_goal(obs: Mapping[str, np.ndarray]) -> float:
        return norm((obs["object_pos"] - obs["goal_pos"])[:2])

    @staticmethod
    def _hand_object(obs: Mapping[str, np.ndarray]) -> float:
        return norm(obs["tips_arm"] - obs["object_pos"])

    def raw_components(self, obs: Mapping[str, np.ndarray]) -> dict[str, Any]:
        return {
            "hand_object_distance": self._hand_object(obs),
            "object_goal_distance": self._object_goal(obs),
            "object_velocity": obs["object_velp"],
            "hand_velocity": obs["tips_velp"],
            "joint_velocity": obs["qvel"],
            "action_magnitude": obs["action"],
            "action_rate": obs["action"] - obs["prev_action"],
            "success": float(self.success(obs)),
        }

    def success(self, obs: Mapping[str, np.ndarray]) -> bool:
        return self._object_goal(obs) < PUSHER_SUCCESS

    def progress(self, obs: Mapping[str, np.ndarray], initial: Mapping[str, np.ndarray]) -> float:
        reach = fraction_closed(self._hand_object(obs), self._hand_object(initial))
        place = fraction_closed(self._object_goal(obs), self._object_goal(initial))
        return REACH_SHARE * reach + (1.0 - REACH_SHARE) * place
