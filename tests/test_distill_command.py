"""`crwm distill` end to end, and the packaged synthetic default artifact it made."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from crwm.artifact import load_artifact
from crwm.cli import main
from crwm.commands import distill as distill_command
from crwm.distill.generator import generate, write_dataset
from crwm.distill.world import EDGES, default_world
from crwm.errors import DatasetError, InputError
from crwm.graph import CausalGraph
from crwm.task import list_tasks

RELEASED = Path(__file__).resolve().parents[2] / "shared" / "data" / "bidexhands_macro.csv"


def run(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="crwm")
    distill_command.register(parser.add_subparsers())
    args = parser.parse_args(["distill", *argv])
    return args.func(args)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    folder = tmp_path_factory.mktemp("world")
    write_dataset(generate(default_world(), T=6000, seed=0), folder, command="python -m crwm.distill.world X")
    return folder


def test_distill_writes_a_synthetic_artifact_with_its_command(dataset, tmp_path, capsys):
    out = tmp_path / "crwm.json"
    assert run(str(dataset), "--out", str(out), "--outer", "2", "--inner", "100", "--quiet") == 0
    a = load_artifact(out)
    assert a.is_synthetic
    assert a.provenance.command.startswith("python -m crwm.distill.world X && crwm distill ")
    assert "--outer 2 --inner 100" in a.provenance.command
    assert a.provenance.tasks == sorted(t.id for t in list_tasks())
    assert len(a.provenance.dataset_sha256 or "") == 64
    assert not out.with_name("crwm.json.ckpt").exists()
    printed = capsys.readouterr().out
    assert "valid:" in printed and "spurious:" in printed


def test_static_ablation_and_options_reach_the_hyperparameters(dataset, tmp_path):
    out = tmp_path / "static.json"
    run(
        str(dataset),
        "--out",
        str(out),
        "--outer",
        "1",
        "--inner",
        "40",
        "--ablation",
        "static",
        "no_dag",
        "--gamma",
        "5",
        "--edge-score",
        "mean_inst",
        "--quiet",
    )
    h = load_artifact(out).hyperparameters
    assert h["emd"] is False and h["dag"] is False and h["gamma"] == 5.0 and h["edge_score"] == "mean_inst"


def test_bad_invocations_say_how_to_fix_them(dataset, tmp_path):
    with pytest.raises(InputError, match="--out"):
        run(str(dataset))
    with pytest.raises(InputError, match="not a folder"):
        run(str(tmp_path / "missing"), "--out", str(tmp_path / "x.json"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="steps.parquet"):
        run(str(tmp_path / "empty"), "--out", str(tmp_path / "x.json"))
    # Through the real command line the same problem is a one-line error and exit status 2.
    assert main(["distill", str(tmp_path / "empty"), "--out", str(tmp_path / "x.json")]) == 2


@pytest.mark.skipif(not RELEASED.is_file(), reason="the released BiDexHands file is not present")
def test_csv_input_prints_the_prior_edges_into_score(capsys):
    assert run(str(RELEASED)) == 0
    printed = capsys.readouterr().out
    assert "strongest edges into score" in printed
    assert "skipped 80 rows (missing score)" in printed and "shadow_hand_door_open_inward" in printed


def test_packaged_default_is_synthetic_and_covers_the_registered_tasks():
    a = load_artifact()
    assert a.is_synthetic and "crwm distill" in a.provenance.command
    needed = {c for t in list_tasks() for c in t.components if c != "success"}
    assert needed <= set(a.variables)
    graph = CausalGraph(a)
    cls = graph.classify()
    truth = default_world()
    assert sorted(cls.valid) == sorted(truth.valid)
    assert {"object_velocity", "gripper_opening", "hand_velocity"} <= set(cls.spurious)
    active = {(e.source, e.target) for e in graph.edges()}
    assert {("hand_object_distance", "object_goal_distance"), ("object_goal_distance", "score")} <= active
    # No edge the world does not have: the threshold did not let noise through.
    assert active <= {(s, t) for s, t, _ in EDGES}
    assert np.all(np.asarray(a.M_prior)[:, a.variables.index("score")] == 0)
    json.dumps(a.metrics)  # plain JSON all the way down
