"""The recorder: scripted Fetch successes and near-miss failures through the collection's task adapters."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("crwm.envs", reason="recording drives the collection's task adapters")
pytest.importorskip("gymnasium_robotics")

from crwm.dataset import validate_step_table  # noqa: E402
from crwm.trajectories.record import CONTROLLERS, record_task, rollout  # noqa: E402


@pytest.mark.parametrize("task", list(CONTROLLERS))
def test_scripted_controller_succeeds_and_its_near_misses_fail(task: str) -> None:
    _, modes = CONTROLLERS[task]
    assert rollout(task, "scripted", seed=1)[-1]["success"]
    finals = [rollout(task, mode, seed=1)[-1] for mode in modes]
    assert sum(not f["success"] for f in finals) >= len(modes) - 1
    # A near miss ends near the goal, not anywhere on the table: within 30 cm of it, or, for a block left
    # on the table under a goal in the air, within 15 cm of the point below it.
    key = "grip_pos" if task == "FetchReach-v4" else "object_pos"
    for f in finals:
        gap = f["obs"][key] - f["obs"]["goal_pos"]
        assert np.linalg.norm(gap) < 0.3 or np.linalg.norm(gap[:2]) < 0.15


def test_record_task_keeps_only_outcomes_that_match_the_intent() -> None:
    table = record_task("FetchReach-v4", n_success=2, n_failure=2, seed=3, log=lambda _: None)
    validate_step_table(table)
    d = table.to_pydict()
    last = {}
    for run, ep, t, s in zip(d["run_id"], d["episode"], d["t"], d["success"], strict=True):
        if t == max(tt for r, e, tt in zip(d["run_id"], d["episode"], d["t"], strict=True) if (r, e) == (run, ep)):
            last[(run, ep)] = s
    assert sorted(last.values()) == [False, False, True, True]
    assert all(s == (run == "scripted") for (run, _), s in last.items())
    assert {"obs.grip_pos", "obs.goal_pos", "var.hand_goal_distance", "env_reward"} <= set(table.column_names)
