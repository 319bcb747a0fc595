"""validate_reward_code on reward code in the styles LLMs write, with pruned / present / unknown verdicts."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from crwm.commands import validate as validate_command
from crwm.errors import InputError
from crwm.tools.validate import ValidationReport, validate_reward_code

# Eureka style: torch, type hints, temperature variables, a jit decorator; spurious velocity weighted 0.
EUREKA = """
import torch
from typing import Tuple, Dict

@torch.jit.script
def compute_reward(grip_pos: torch.Tensor, object_pos: torch.Tensor, goal_pos: torch.Tensor,
                   object_velp: torch.Tensor) -> Tuple[torch.Tensor, Dict[str, torch.Tensor]]:
    dist_temp: float = 0.1
    reach_temp: float = 0.2
    d_goal = torch.norm(object_pos - goal_pos, p=2, dim=-1)
    d_hand = torch.norm(grip_pos - object_pos, p=2, dim=-1)
    r_goal = torch.exp(-d_goal / dist_temp)
    r_hand = torch.exp(-d_hand / reach_temp)
    vel_pen = torch.norm(object_velp, dim=-1)
    w_vel = 0.0  # spurious per the causal graph
    total = 1.0 * r_goal + 0.5 * r_hand + w_vel * vel_pen
    return total, {"object_goal_distance": r_goal, "hand_object_distance": r_hand, "object_velocity": vel_pen}
"""

# Text2Reward style: numpy on an obs dict, staged reward with a helper and module constants.
TEXT2REWARD = """
import numpy as np

REACH_SCALE = 5.0
STAGE_BONUS = 1.0

def staged(d, scale):
    return 1.0 - np.tanh(scale * d)

def compute_reward(obs):
    tcp_to_obj = np.linalg.norm(obs["grip_pos"] - obs["object_pos"], axis=-1)
    obj_to_goal = np.linalg.norm(obs["object_pos"] - obs["goal_pos"], axis=-1)
    reaching = staged(tcp_to_obj, REACH_SCALE)
    placing = staged(obj_to_goal, REACH_SCALE)
    grasped = (tcp_to_obj < 0.02).astype(np.float64)
    reward = reaching + grasped * (STAGE_BONUS + placing)
    return reward, {"reaching": reaching, "placing": placing, "is_grasped": grasped}
"""

# A threshold on the spurious input: zero gradient almost everywhere, yet the total depends on it.
THRESHOLD = """
import torch

def compute_reward(object_pos, goal_pos, object_velp):
    d = torch.norm(object_pos - goal_pos, dim=-1)
    too_fast = (torch.norm(object_velp, dim=-1) > 5.0).float()
    return -d - too_fast, {"object_goal_distance": d, "too_fast": too_fast}
"""

# Control flow the static walk cannot follow, though the spurious input is really unused in the total.
BRANCHY = """
import torch

def compute_reward(object_pos, goal_pos, object_velp):
    d = torch.norm(object_pos - goal_pos, dim=-1)
    total = -d
    for k in range(2):
        total = total + 0.0 * torch.norm(object_velp, dim=-1)
    return total, {"d": d}
"""


def verdicts(report: ValidationReport) -> dict[str, str]:
    return {v.component: v.verdict for v in report.verdicts}


def test_eureka_style_prunes_the_zero_weighted_term() -> None:
    report = validate_reward_code(EUREKA, spurious=["object_velp", "goal_position"], task="FetchPush-v4")
    assert report.ok, report.errors
    assert verdicts(report) == {"object_velp": "pruned", "goal_position": "present"}
    goal = report.verdicts[1]
    assert goal.inputs == ["goal_pos"] and goal.static == "depends" and goal.dynamic == "changed"
    assert goal.lines == [10]
    assert report.torch_inputs is True and report.deterministic and report.single_step_ok
    assert report.inputs_used == ["grip_pos", "object_pos", "goal_pos", "object_velp"]
    assert report.components_returned == ["object_goal_distance", "hand_object_distance", "object_velocity"]
    assert report.isolation in ("bwrap+rlimits", "rlimits")
    assert {"compile", "static", "dynamic", "total"} <= set(report.timings_ms)


def test_text2reward_style_obs_dict_and_absent_spurious_input() -> None:
    report = validate_reward_code(TEXT2REWARD, spurious=["object_velp", "hand_position"], task="FetchPickAndPlace-v4")
    assert report.ok, report.errors
    assert report.takes_obs_dict and set(report.inputs_used) == {"grip_pos", "object_pos", "goal_pos"}
    assert verdicts(report) == {"object_velp": "pruned", "hand_position": "present"}
    assert "never reads" in report.verdicts[0].why


def test_threshold_dependence_is_found_statically_and_dynamically() -> None:
    report = validate_reward_code(THRESHOLD, spurious=["object_velp"], task="FetchPush-v4")
    (v,) = report.verdicts
    assert v.verdict == "present" and v.static == "depends" and v.dynamic == "changed"
    assert v.lines == [6]


def test_branches_fail_closed_to_unknown() -> None:
    report = validate_reward_code(BRANCHY, spurious=["object_velp"], task="FetchPush-v4")
    (v,) = report.verdicts
    assert v.verdict == "unknown" and v.static == "unknown" and v.dynamic == "identical"
    assert "For statement" in v.why


def test_zero_weighted_term_without_an_observation_is_pruned_through_the_term() -> None:
    # Without a task there are no component sources, and no observation key names object_velocity.
    space = {"grip_pos": [3], "object_pos": [3], "goal_pos": [3], "object_velp": [3]}
    report = validate_reward_code(EUREKA, spurious=["object_velocity"], observation_space=space)
    (v,) = report.verdicts
    assert v.verdict == "pruned" and v.inputs == [] and v.terms == ["object_velocity"]


def test_spurious_name_without_any_carrier_is_unknown_with_why() -> None:
    space = {"grip_pos": [3], "object_pos": [3], "goal_pos": [3], "object_velr": [3]}
    report = validate_reward_code(DERIVED, spurious=["object_angular_velocity"], observation_space=space)
    (v,) = report.verdicts
    assert v.verdict == "unknown" and v.terms == [] and "no observation carries it" in v.why


def test_without_observation_space_shapes_come_from_the_pool() -> None:
    code = (
        "import torch\n"
        "def compute_reward(object_position, goal_position, object_velocity):\n"
        "    d = torch.norm(object_position - goal_position, dim=-1)\n"
        "    return -d + 0.0 * torch.norm(object_velocity, dim=-1), {'object_goal_distance': d}\n"
    )
    report = validate_reward_code(code, spurious=["object_velocity"])
    assert report.ok and report.input_shapes["object_position"] == [3]
    assert verdicts(report) == {"object_velocity": "pruned"}


def test_unknown_observation_is_a_contract_error() -> None:
    code = "def compute_reward(grip_pos, door_angle):\n    return -grip_pos.sum(-1) + door_angle[:, 0], {}\n"
    report = validate_reward_code(code, task="FetchReach-v4")
    assert not report.ok and report.inputs_unknown == ["door_angle"]
    assert report.errors[0].kind == "contract" and report.errors[0].line == 2 and "grip_pos" in report.errors[0].fix


def test_syntax_error_reports_line_and_column_without_running() -> None:
    report = validate_reward_code("import torch\ndef compute_reward(x):\n    return (x, {}\n")
    assert not report.ok
    e = report.errors[0]
    assert e.kind == "compile" and e.line == 3 and e.col is not None and e.fix


def test_nan_and_single_step_failures_are_reported() -> None:
    code = (
        "import numpy as np\n"
        "def compute_reward(obs):\n"
        "    a = obs['object_position']\n"
        "    return np.log(a[:, 0]) + a[1, 0], {'log': np.log(a[:, 0])}\n"
    )
    report = validate_reward_code(code)
    assert "total" in report.nonfinite and report.nonfinite["log"].nan > 0
    assert report.single_step_ok is False and not report.ok


def test_sample_inputs_are_used_as_given() -> None:
    code = "def compute_reward(a, v):\n    return a[:, 0] + 0.0 * v[:, 0], {}\n"
    samples = {"a": np.ones((5, 2)), "v": np.full((5, 1), 3.0)}
    report = validate_reward_code(code, spurious=["v"], sample_inputs=samples)
    assert report.input_shapes == {"a": [2], "v": [1]} and verdicts(report) == {"v": "pruned"}
    with pytest.raises(InputError, match="sample_inputs lack"):
        validate_reward_code(code, sample_inputs={"a": np.ones((5, 2))})


def test_fenced_reply_is_extracted_and_said_so() -> None:
    report = validate_reward_code("Here you go:\n```python\n" + EUREKA + "```\n", task="FetchPush-v4")
    assert report.ok and report.extracted
    report = validate_reward_code("The reward:\n" + EUREKA + "\nIt prunes velocity.", task="FetchPush-v4")
    assert report.ok and report.extracted


def cli_main(argv: list[str]) -> int:
    """`crwm validate ...` through the command's own parser, so the test needs no other subcommand."""
    from crwm.errors import CRWMError

    parser = argparse.ArgumentParser(prog="crwm")
    validate_command.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except CRWMError:
        return 2


def test_cli_validate_writes_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "reward.py"
    path.write_text(EUREKA)
    rc = cli_main(["validate", str(path), "--task", "FetchPush-v4", "--spurious", "object_velp", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["ok"] and out["verdicts"][0]["verdict"] == "pruned"
    bad = tmp_path / "bad.py"
    bad.write_text(THRESHOLD)
    assert cli_main(["validate", str(bad), "--task", "FetchPush-v4", "--spurious", "object_velp"]) == 1
    assert "present" in capsys.readouterr().out
    assert cli_main(["validate", str(tmp_path / "missing.py")]) == 2


def test_cli_takes_spurious_components_from_a_graph(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from crwm.artifact import CRWMArtifact, Provenance

    # object_goal_distance -> score is the only edge: hand_object_distance and object_velocity are spurious
    variables = ["object_goal_distance", "hand_object_distance", "object_velocity", "score"]
    M = np.zeros((4, 4))
    M[3, 0] = 1.0
    graph = tmp_path / "crwm.json"
    CRWMArtifact.from_matrices(M, variables, Provenance(kind="collected")).save(graph)
    path = tmp_path / "reward.py"
    path.write_text(DERIVED)
    rc = cli_main(["validate", str(path), "--graph", str(graph), "--task", "FetchPush-v4", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    # hand_object_distance through its returned term; object_velocity through object_velp, its task
    # source, which the reward never reads
    assert {v["component"]: v["verdict"] for v in out["verdicts"]} == {
        "hand_object_distance": "pruned",
        "object_velocity": "pruned",
    }


# The spurious component has no observation of its own; the components dict names it.
DERIVED = """
import torch

def compute_reward(grip_pos, object_pos, goal_pos):
    d_goal = torch.norm(object_pos - goal_pos, dim=-1)
    hand_object_distance = torch.norm(grip_pos - object_pos, dim=-1)
    total = -d_goal - 0.0 * hand_object_distance
    comps = {"object_goal_distance": d_goal}
    comps["hand_object_distance"] = hand_object_distance
    return total, comps
"""


def test_derived_component_is_checked_through_its_returned_term() -> None:
    report = validate_reward_code(DERIVED, spurious=["hand_object_distance"], task="FetchPush-v4")
    (v,) = report.verdicts
    assert v.verdict == "pruned" and v.inputs == [] and v.terms == ["hand_object_distance"]
    assert v.static == "independent" and v.dynamic == "identical"


def test_derived_component_behind_a_threshold_is_present() -> None:
    code = DERIVED.replace("- 0.0 * hand_object_distance", "- 0.2 * (hand_object_distance > 0.5).float()")
    report = validate_reward_code(code, spurious=["hand_object_distance"], task="FetchPush-v4")
    (v,) = report.verdicts
    assert v.verdict == "present" and v.static == "depends" and v.dynamic == "changed" and v.lines == [6]


def test_task_component_sources_name_the_carrying_observation() -> None:
    report = validate_reward_code(EUREKA, spurious=["object_velocity"], task="FetchPush-v4")
    (v,) = report.verdicts
    assert v.verdict == "pruned" and v.inputs == ["object_velp"] and v.terms == ["object_velocity"]
