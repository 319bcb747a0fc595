"""Name normalization onto the pool, and the report on the authors' released component names."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from crwm.normalize import normalize_name, normalize_names
from crwm.pool import CATEGORIES, load_pool
from tests.conftest import SHARED_DATA


def test_pool_is_complete() -> None:
    pool = load_pool()
    assert len(pool.components) >= 40
    assert {c.category for c in pool.components} == set(CATEGORIES)


@pytest.mark.parametrize(
    ("name", "component", "method"),
    [
        ("pot_position", "object_position", "rule"),
        ("scissors_position", "object_position", "rule"),
        ("w_bottle_vel_reward", "object_velocity", "rule"),
        ("r_hand_to_object_reward", "hand_object_distance", "rule"),
        ("success_bonus", "success", "exact"),
        ("object_goal_distance", "object_goal_distance", "exact"),
        ("smooth_reward", "action_rate", "alias"),
    ],
)
def test_names_map_onto_the_pool(name: str, component: str, method: str) -> None:
    m = normalize_name(name)
    assert (m.component, m.method) == (component, method)
    assert 0 < m.confidence <= 1


def test_unmapped_names_are_reported_not_dropped() -> None:
    report = normalize_names(["quantum_flux_reward", "cube_pos"])
    assert [m.component for m in report.mappings] == [None, "object_position"]
    assert report.proposed_extensions == ["quantum_flux"]
    assert report.counts["unmapped"] == 1
    assert normalize_name("door_penalty").sense_hint == "cost"


@pytest.mark.skipif(not (SHARED_DATA / "bidexhands_macro.csv").exists(), reason="shared data absent")
def test_bidexhands_report() -> None:
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "crwm.cli",
            "components",
            "report",
            str(SHARED_DATA / "bidexhands_macro.csv"),
            "--held-out",
            "shadow_hand_door_open_inward",
            "--json",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    report = json.loads(out.stdout)
    assert report["all"]["n"] == 92
    assert report["all"]["exact"] + report["all"]["rule"] >= 45
    assert report["all"]["unmapped"] <= 5
    assert report["held_out"]["coverage_with_aliases"] >= 0.9
