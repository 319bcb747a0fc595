"""Prompt rendering (golden files, user overrides) and the two graph tools."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from crwm.errors import InputError
from crwm.prompts import render, render_causal_prompt, render_task_prompt, template_source
from crwm.task import get_task
from crwm.tools import list_components, query_causal_graph
from crwm.tools.model import SYNTHETIC_WARNING

GOLDEN = Path(__file__).parent / "golden"


def golden(name: str, text: str) -> None:
    path = GOLDEN / name
    if os.environ.get("CRWM_UPDATE_GOLDEN"):
        path.write_text(text)
    assert text == path.read_text(), f"{name} changed; rerun with CRWM_UPDATE_GOLDEN=1 if intended"


def test_causal_prompt_golden(artifact_path: Path) -> None:
    r = query_causal_graph(task="FetchPickAndPlace-v4", model=artifact_path)
    golden("causal_system_pick_and_place.txt", r.prompt)
    golden("task_pick_and_place.txt", r.task_prompt or "")
    assert r.prompt == render_causal_prompt(r.triplets, r.valid, r.spurious)  # deterministic


def test_zero_shot_and_llm_prior_golden() -> None:
    golden("zero_shot_system.txt", render("zero_shot_system"))
    golden("llm_prior.txt", render("llm_prior", variables=["a", "b", "score"], score="score", description="toy"))


def test_user_templates_override_packaged_ones(tmp_path: Path) -> None:
    (tmp_path / "task.j2").write_text("custom {{ task_id }}: {{ observation_space|length }} observations\n")
    spec = get_task("FetchReach-v4")
    text = render_task_prompt(spec.id, spec.description, spec.observation_space, template_dir=tmp_path)
    assert text == f"custom FetchReach-v4: {len(spec.observation_space)} observations\n"
    assert "Directive 1" in template_source("causal_system", template_dir=tmp_path)
    with pytest.raises(InputError, match="needs a value"):
        render("task", task_id="x")


def test_list_components_filters() -> None:
    assert {c.category for c in list_components(category="velocity").components} == {"velocity"}
    task = list_components(task="FetchPush-v4").components
    assert {c.name for c in task} == set(get_task("FetchPush-v4").components)
    assert [c.name for c in list_components(query="gripper opening").components] == ["gripper_opening"]
    with pytest.raises(InputError, match="unknown category"):
        list_components(category="vibes")
    with pytest.raises(InputError, match="unknown task"):
        list_components(task="NoSuchTask-v0")


def test_query_by_task_specific_names(artifact_path: Path) -> None:
    r = query_causal_graph(
        components=["tcp_to_cube_dist", "cube_velocity", "moon_phase"], model=artifact_path, format="mermaid"
    )
    assert [(n.name, n.component) for n in r.names] == [
        ("tcp_to_cube_dist", "hand_object_distance"),
        ("cube_velocity", "object_velocity"),
        ("moon_phase", None),
    ]
    assert r.valid == ["hand_object_distance"]
    assert r.spurious == ["object_velocity"]
    assert r.not_covered == ["moon_phase"]
    assert r.mermaid and "hand_object_distance -->" in r.mermaid
    assert r.warnings == [SYNTHETIC_WARNING]
    with pytest.raises(InputError, match="format"):
        query_causal_graph(format="xml", model=artifact_path)  # type: ignore[arg-type]


def test_cli_graph_and_components(artifact_path: Path, tmp_path: Path) -> None:
    def crwm(*args: str) -> str:
        return subprocess.run(
            [sys.executable, "-m", "crwm.cli", *args], capture_output=True, text=True, check=True
        ).stdout

    data = json.loads(crwm("graph", "query", "--model", str(artifact_path), "--task", "FetchPush-v4"))
    assert "object_velocity" in data["spurious"]
    assert crwm(
        "graph", "export", "--model", str(artifact_path), "--format", "csv", "--out", str(tmp_path / "e.csv")
    ).strip() == str(tmp_path / "e.csv")
    assert (tmp_path / "e.csv").read_text().startswith("source,target,weight,sign\n")
    assert json.loads(crwm("components", "list", "--category", "contact", "--json"))["components"]
    bad = subprocess.run(
        [sys.executable, "-m", "crwm.cli", "graph", "show", "--model", str(tmp_path / "no.json")],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and "does not exist" in bad.stderr and "Traceback" not in bad.stderr
