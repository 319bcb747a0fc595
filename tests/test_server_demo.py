"""`crwm demo`: the whole agent flow through a stdio crwm-serve subprocess, and its report."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from crwm.commands.demo import SPURIOUS_WEIGHT, with_spurious_term
from crwm.task import call_reward, get_task, sample_observations
from crwm.tools.synthesize import synthesize_reward
from tests.server_artifact import SPURIOUS, make_artifact


def test_with_spurious_term_adds_one_weighted_term(tmp_path: Path) -> None:
    model = make_artifact(tmp_path / "crwm.json")
    code = synthesize_reward(task="FetchPush-v4", model=model).code
    bad = with_spurious_term(code, "object_velocity", "np.sqrt(np.sum(object_velp ** 2, axis=-1))")
    ns: dict[str, object] = {}
    exec(compile(bad, "<bad>", "exec"), ns)
    ns_good: dict[str, object] = {}
    exec(compile(code, "<good>", "exec"), ns_good)
    obs = sample_observations(get_task("FetchPush-v4").observation_space)
    total, comps = call_reward(ns["compute_reward"], obs)  # type: ignore[arg-type]
    base, _ = call_reward(ns_good["compute_reward"], obs)  # type: ignore[arg-type]
    speed = np.linalg.norm(obs["object_velp"], axis=-1)
    np.testing.assert_allclose(comps["object_velocity"], speed)
    np.testing.assert_allclose(total, base + SPURIOUS_WEIGHT * speed)


def test_demo_walks_the_flow_and_writes_report_and_graph(tmp_path: Path) -> None:
    pytest.importorskip("crwm.tools.validate")
    pytest.importorskip("crwm.tools.auc")
    from crwm.cli import main

    model = make_artifact(tmp_path / "crwm.json")
    out = tmp_path / "demo"
    assert main(["demo", "--model", str(model), "--out", str(out), "--task", "FetchPush-v4"]) == 0
    report = (out / "demo_report.md").read_text()
    steps = json.loads((out / "demo_steps.json").read_text())
    assert (out / "graph.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert str(out / "graph.png") in report and "This CRWM is synthetic" in report
    assert set(steps["query"]["spurious"]) == set(SPURIOUS)
    assert {v["component"]: v["verdict"] for v in steps["validation"]["verdicts"]}["object_velocity"] == "pruned"
    contrast = steps["contrast"]
    assert contrast["component"] == "object_velocity"
    assert {v["component"]: v["verdict"] for v in contrast["validation"]["verdicts"]}["object_velocity"] == "present"
    for auc in (steps["auc"], contrast["auc"]):
        assert 0.0 <= auc["auc"] <= 1.0 and auc["n_success"] > 0 and auc["n_failure"] > 0
    assert "present: object_velocity" in report
    assert (out / "reward_crwm.py").read_text() == steps["synthesized"]["code"]
    assert "Directive 1" in (out / "prompt.md").read_text()
