"""Fetch tasks of gymnasium-robotics (Reach, Push, PickAndPlace, Slide, and a Lift variant).

Privileged state is read from the MuJoCo model through the env's own objects. Velocities are in
m/s and rad/s in the world frame (the env's own observation scales them by the control step).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from crwm.envs.base import Observations, TaskAdapter, fraction_closed, norm

SUCCESS_DISTANCE = 0.05  # the envs' own distance_threshold
LIFT_HEIGHT = 0.2  # FetchLift: the goal sits this far above the block's start
LIFTED_HEIGHT = 0.05  # object_lifted: block clear of the table by this much
REACH_REGION = 0.1  # FetchReach goal_reached: a coarse region around the goal, wider than success
REACH_SHARE = 0.2  # object tasks: share of progress earned by bringing the gripper to the object


def _register() -> None:
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)


class FetchAdapter(TaskAdapter):
    """Shared state reading of the Fetch arm; `has_object` tasks add the block's state."""

    has_object = True
    locked_gripper = False  # the env pins the fingers shut (Reach, Push, Slide)

    def _make_base_env(self) -> gym.Env:
        _register()
        return gym.make(self.env_id, reward_type="dense")

    def policy_observation(self, raw_obs: Any) -> np.ndarray:
        return np.concatenate([raw_obs["observation"], raw_obs["desired_goal"]]).astype(np.float32)

    def _ids(self, model: Any) -> dict[str, Any]:
        """Site, body and joint indices of this model, looked up once (name lookups dominate otherwise)."""
        cached = getattr(self, "_cached_ids", None)
        if cached is not None and cached["model"] is model:
            return cached
        ids: dict[str, Any] = {"model": model, "grip": model.site("robot0:grip").id}
        fingers = ("robot0:l_gripper_finger_joint", "robot0:r_gripper_finger_joint")
        ids["finger_qpos"] = [int(model.jnt_qposadr[model.joint(j).id]) for j in fingers]
        if self.has_object:
            ids["object"] = model.site("object0").id
            links = ("robot0:l_gripper_finger_link", "robot0:r_gripper_finger_link")
            ids["finger_bodies"] = [model.body(b).id for b in links]
            ids["block"] = model.body("object0").id
        self._cached_ids = ids
        return ids

    @staticmethod
    def _site_velocity(model: Any, data: Any, site: int) -> tuple[np.ndarray, np.ndarray]:
        """World-frame (linear m/s, angular rad/s) velocity of a site."""
        res = np.zeros(6)
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_SITE, site, res, 0)
        return res[3:], res[:3]

    def observations(
        self, env: gym.Env, action: np.ndarray | None = None, prev_action: np.ndarray | None = None
    ) -> Observations:
        u: Any = env.unwrapped
        m, d = u.model, u.data
        ids = self._ids(m)
        zeros = np.zeros(4)
        grip_pos = d.site_xpos[ids["grip"]].copy()
        obs: Observations = {
            "grip_pos": grip_pos,
            "grip_velp": self._site_velocity(m, d, ids["grip"])[0],
            "gripper_state": d.qpos[ids["finger_qpos"]].astype(np.float64),
            "goal_pos": np.asarray(u.goal, dtype=np.float64).copy(),
            "action": np.asarray(action if action is not None else zeros, dtype=np.float64),
            "prev_action": np.asarray(prev_action if prev_action is not None else zeros, dtype=np.float64),
        }
        if self.has_object:
            from gymnasium_robotics.utils import rotations

            object_pos = d.site_xpos[ids["object"]].copy()
            velp, velr = self._site_velocity(m, d, ids["object"])
            rot = rotations.mat2euler(d.site_xmat[ids["object"]].reshape(3, 3))
            obs.update(
                object_pos=object_pos,
                object_velp=velp,
                object_velr=velr,
                object_rot=np.asarray(rot, dtype=np.float64),
                object_rel_pos=object_pos - grip_pos,
                finger_contact=self._finger_contact(m, d, ids),
                table_height=np.array([u.height_offset], dtype=np.float64),
            )
        return obs

    @staticmethod
    def _finger_contact(m: Any, d: Any, ids: dict[str, Any]) -> np.ndarray:
        """(left, right): whether each finger touches the block, from the active contacts."""
        if d.ncon == 0:
            return np.zeros(2)
        b1 = m.geom_bodyid[d.contact.geom1[: d.ncon]]
        b2 = m.geom_bodyid[d.contact.geom2[: d.ncon]]
        block = ids["block"]
        touch = [np.any(((b1 == f) & (b2 == block)) | ((b2 == f) & (b1 == block))) for f in ids["finger_bodies"]]
        return np.asarray(touch, dtype=np.float64)

    def raw_components(self, obs: Mapping[str, np.ndarray]) -> dict[str, Any]:
        goal = obs["goal_pos"]
        out: dict[str, Any] = {
            "hand_velocity": obs["grip_velp"],
            "gripper_opening": self._gripper_opening(obs),
            "action_magnitude": obs["action"],
            "action_rate": obs["action"] - obs["prev_action"],
            "success": float(self.success(obs)),
        }
        if not self.has_object:
            d = norm(obs["grip_pos"] - goal)
            out.update(hand_goal_distance=d, goal_reached=float(d < REACH_REGION))
            return out
        height = float(obs["object_pos"][2] - obs["table_height"][0])
        to_goal = (goal - obs["object_pos"])[:2]
        direction = to_goal / max(norm(to_goal), 1e-6)
        out.update(
            hand_object_distance=norm(obs["object_rel_pos"]),
            object_goal_distance=norm(goal - obs["object_pos"]),
            object_velocity=obs["object_velp"],
            object_angular_velocity=obs["object_velr"],
            object_height=height,
            object_lifted=float(height > LIFTED_HEIGHT),
            is_grasped=float(obs["finger_contact"].min()),
            object_velocity_to_goal=float(obs["object_velp"][:2] @ direction),
        )
        return out

    def _gripper_opening(self, obs: Mapping[str, np.ndarray]) -> float:
        """Finger width in m; where the env locks the fingers, the opening the policy commands (action[3])."""
        if self.locked_gripper:
            return float(obs["action"][3])
        return float(np.sum(obs["gripper_state"]))

    def _goal_error(self, obs: Mapping[str, np.ndarray]) -> float:
        achieved = obs["object_pos"] if self.has_object else obs["grip_pos"]
        return norm(achieved - obs["goal_pos"])

    def success(self, obs: Mapping[str, np.ndarray]) -> bool:
        return self._goal_error(obs) < SUCCESS_DISTANCE

    def progress(self, obs: Mapping[str, np.ndarray], initial: Mapping[str, np.ndarray]) -> float:
        place = fraction_closed(self._goal_error(obs), self._goal_error(initial))
        if not self.has_object:
            return place
        reach = fraction_closed(norm(obs["object_rel_pos"]), norm(initial["object_rel_pos"]))
        return REACH_SHARE * reach + (1.0 - REACH_SHARE) * place


class FetchReach(FetchAdapter):
    task_id = env_id = "FetchReach-v4"
    has_object = False
    locked_gripper = True


class FetchPush(FetchAdapter):
    task_id = env_id = "FetchPush-v4"
    locked_gripper = True


class FetchPickAndPlace(FetchAdapter):
    task_id = env_id = "FetchPickAndPlace-v4"


class FetchSlide(FetchAdapter):
    task_id = env_id = "FetchSlide-v4"
    locked_gripper = True


class FetchLift(FetchAdapter):
    """FetchPickAndPlace with the goal straight above the block: lifting is the whole task."""

    task_id = "FetchLift-v4"
    env_id = "FetchPickAndPlace-v4"

    def on_reset(self, env: gym.Env, raw_obs: Any) -> Any:
        u: Any = env.unwrapped
        block = u._utils.get_site_xpos(u.model, u.data, "object0").copy()
        u.goal = block + np.array([0.0, 0.0, LIFT_HEIGHT])
        return {**raw_obs, "desired_goal": u.goal.copy()}
