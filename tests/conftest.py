"""Shared fixtures: a small hand-built CRWM artifact with a known graph."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from crwm.artifact import CRWMArtifact, Provenance

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
VARIABLES = [
    "hand_object_distance",
    "is_grasped",
    "object_goal_distance",
    "object_velocity",
    "gripper_opening",
    "action_magnitude",
    "score",
]


def small_matrix() -> np.ndarray:
    """hand_object_distance -> is_grasped -> object_goal_distance -> score; velocity -> gripper (no path)."""
    ix = {v: i for i, v in enumerate(VARIABLES)}
    M = np.zeros((len(VARIABLES), len(VARIABLES)))

    def edge(src: str, dst: str, w: float) -> None:
        M[ix[dst], ix[src]] = w

    edge("hand_object_distance", "is_grasped", -0.6)
    edge("is_grasped", "object_goal_distance", -0.5)
    edge("object_goal_distance", "score", -0.7)
    edge("object_velocity", "gripper_opening", 0.4)
    edge("action_magnitude", "object_velocity", 0.02)  # below the threshold: noise
    edge("hand_object_distance", "object_velocity", 0.01)
    np.fill_diagonal(M, 0.5)  # persistence: never an edge
    return M


@pytest.fixture
def artifact() -> CRWMArtifact:
    return CRWMArtifact.from_matrices(
        small_matrix(), VARIABLES, Provenance(kind="synthetic", tasks=["toy"], command="tests/conftest.py")
    )


@pytest.fixture
def artifact_path(tmp_path: Path, artifact: CRWMArtifact) -> Path:
    return artifact.save(tmp_path / "crwm.json")
