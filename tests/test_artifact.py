"""The artifact's JSON contract, its validation messages and the exports."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from crwm.artifact import CRWMArtifact, load_artifact
from crwm.errors import ArtifactError
from crwm.export import export, to_csv, to_dot, to_mermaid
from crwm.graph import CausalGraph


def test_json_has_exactly_the_contract_keys(artifact_path: Path) -> None:
    raw = json.loads(artifact_path.read_text())
    assert set(raw) == {
        "M_inv",
        "variables",
        "score",
        "edge_score",
        "M_prior",
        "M_conf",
        "hyperparameters",
        "metrics",
        "provenance",
    }
    assert set(raw["provenance"]) == {
        "kind",
        "tasks",
        "dataset_sha256",
        "command",
        "crwm_version",
        "created",
        "format_version",
    }
    assert load_artifact(artifact_path) == CRWMArtifact.model_validate(raw)


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda a: a["M_inv"].pop(), "M_inv has shape"),
        (lambda a: a["variables"].remove("score"), "score node 'score' is not among"),
        (lambda a: a["variables"].__setitem__(1, "hand_object_distance"), "appear more than once"),
        (lambda a: a["edge_score"][0].__setitem__(0, float("inf")), "non-finite"),
        (lambda a: a.pop("M_inv"), "M_inv: Field required"),
        (lambda a: a.__setitem__("extra", 1), "extra: Extra inputs"),
    ],
)
def test_invalid_artifacts_say_what_is_wrong(tmp_path: Path, artifact_path: Path, mutate, message: str) -> None:
    raw = json.loads(artifact_path.read_text())
    mutate(raw)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(raw))
    with pytest.raises(ArtifactError, match=message):
        load_artifact(bad)


def test_missing_and_broken_files(tmp_path: Path) -> None:
    with pytest.raises(ArtifactError, match="does not exist"):
        load_artifact(tmp_path / "none.json")
    (tmp_path / "x.json").write_text("{")
    with pytest.raises(ArtifactError, match="not valid JSON"):
        load_artifact(tmp_path / "x.json")


def test_exports(tmp_path: Path, artifact: CRWMArtifact) -> None:
    g = CausalGraph(artifact)
    csv = to_csv(g).splitlines()
    assert csv[0] == "source,target,weight,sign"
    assert csv[1] == "object_goal_distance,score,1.000000,-1"
    assert len(csv) == 5
    assert "object_goal_distance -->|-1.00| score" in to_mermaid(g)
    assert '"is_grasped" -> "object_goal_distance"' in to_dot(g)
    root = ET.parse(export(g, "graphml", tmp_path / "g.graphml")).getroot()
    ns = {"g": "http://graphml.graphdrawing.org/xmlns"}
    assert len(root.findall(".//g:edge", ns)) == 4
    png = export(g, "png", tmp_path / "g.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
