"""The hand-written synthetic world behind the interim default artifact, over pool names and registered tasks.

Run `python -m crwm.distill.world DIR` to write its dataset, then `crwm distill DIR --out
crwm/data/default_crwm.json` distills the packaged default from it (provenance kind "synthetic").
The graph is plausible, not measured: reaching the object and the goal drives score, while velocities,
gripper opening and action smoothness are effects of the same causes that never reach score — the
spurious components a reward designer should leave out. It is replaced once real data is collected.
"""

from __future__ import annotations

import argparse
import shlex
import sys

from crwm.distill.generator import GroundTruth, generate, ground_truth_from_edges, write_dataset
from crwm.pool import load_pool
from crwm.task import list_tasks

# (source, target, weight): the sign says whether more of the source means more of the target.
EDGES: tuple[tuple[str, str, float], ...] = (
    ("action_magnitude", "joint_velocity", 0.6),
    ("action_magnitude", "hand_velocity", 0.5),
    ("action_magnitude", "action_rate", 0.5),
    ("joint_velocity", "hand_velocity", 0.4),
    ("joint_velocity", "hand_goal_distance", -0.5),
    ("joint_velocity", "hand_object_distance", -0.5),
    ("hand_goal_distance", "goal_reached", -0.6),
    ("hand_goal_distance", "score", -0.4),
    ("goal_reached", "score", 0.5),
    ("hand_object_distance", "is_grasped", -0.6),
    ("hand_object_distance", "object_goal_distance", 0.5),
    ("hand_object_distance", "object_velocity_to_goal", -0.5),
    ("is_grasped", "gripper_opening", -0.5),
    ("is_grasped", "object_height", 0.6),
    ("object_height", "object_lifted", 0.6),
    ("object_lifted", "score", 0.4),
    ("object_velocity_to_goal", "object_goal_distance", -0.6),
    ("object_velocity_to_goal", "object_velocity", 0.5),
    ("hand_velocity", "object_velocity", 0.3),
    ("object_velocity", "object_angular_velocity", 0.5),
    ("object_goal_distance", "score", -0.6),
)
# Contact-like edges: they act only while the driver is high (a grasp needs a moving hand, a push a grasp).
TRANSIENT: tuple[tuple[str, str, str], ...] = (
    ("hand_object_distance", "is_grasped", "joint_velocity"),
    ("hand_object_distance", "object_velocity_to_goal", "is_grasped"),
)


def default_world(seed: int = 0) -> GroundTruth:
    """The world over the registered tasks' components (their `success` is the score node)."""
    pool = load_pool()
    tasks = {t.id: [c for c in t.components if c != "success"] for t in list_tasks()}
    variables = sorted(
        {c for cs in tasks.values() for c in cs} | {v for e in EDGES for v in e[:2]} - {"score"}
    )
    for v in variables:
        pool.get(v)  # every variable is a pool component
    return ground_truth_from_edges(variables, EDGES, TRANSIENT, tasks, regime="gate", seed=seed)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Write the synthetic dataset behind the default CRWM artifact.")
    ap.add_argument("out", help="dataset folder to write")
    ap.add_argument("--T", type=int, default=30_000, help="steps in total over all tasks")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    command = shlex.join(["python", "-m", "crwm.distill.world", *(sys.argv[1:] if argv is None else argv)])
    syn = generate(default_world(args.seed), T=args.T, seed=args.seed)
    write_dataset(syn, args.out, command)
    print(f"wrote {args.out}: {syn.steps.num_rows} steps, {syn.macro.num_rows} runs; valid {syn.truth.valid}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
