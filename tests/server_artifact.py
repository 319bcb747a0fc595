"""A small hand-made CRWM over FetchPush components, with a known valid / spurious split, for the server tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from crwm.artifact import CRWMArtifact, Provenance

VARIABLES = [
    "hand_velocity",
    "hand_object_distance",
    "object_goal_distance",
    "object_velocity",
    "object_angular_velocity",
    "object_height",
    "gripper_opening",
    "action_magnitude",
    "score",
]
# j -> i with weight M[i][j]: action -> hand velocity -> (closer) hand-object -> object-goal -> score.
EDGES = {
    ("action_magnitude", "hand_velocity"): 0.5,
    ("hand_velocity", "hand_object_distance"): -0.4,
    ("hand_object_distance", "object_goal_distance"): 0.6,
    ("object_goal_distance", "score"): -0.8,
    # Spurious: the object moves when pushed, but its speed does not make the push succeed.
    ("hand_velocity", "object_velocity"): 0.7,
    ("object_velocity", "object_angular_velocity"): 0.5,
}
VALID = ["hand_velocity", "hand_object_distance", "object_goal_distance", "action_magnitude"]
SPURIOUS = ["object_velocity", "object_angular_velocity", "object_height", "gripper_opening"]


def make_artifact(path: Path, kind: str = "synthetic") -> Path:
    """Write the artifact to `path`: strong edges above plus weak noise that the 2-means threshold removes."""
    n = len(VARIABLES)
    idx = {v: i for i, v in enumerate(VARIABLES)}
    rng = np.random.default_rng(0)
    M = rng.uniform(-0.03, 0.03, size=(n, n))
    M[:, idx["score"]] = 0.0
    np.fill_diagonal(M, 0.0)
    for (src, dst), w in EDGES.items():
        M[idx[dst], idx[src]] = w
    art = CRWMArtifact.from_matrices(
        M,
        VARIABLES,
        Provenance(kind=kind, tasks=["FetchPush-v4"], command="tests/server_artifact.py"),  # type: ignore[arg-type]
    )
    return art.save(path)
