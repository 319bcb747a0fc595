"""Record real trajectories with the Fetch task adapters: scripted successes and near-miss failures.

Successes come from a scripted controller; failures from the same controller with one thing wrong
(goal offset, early stop, dropped grasp, pushing past the goal, fast wiggling near the object), never
from random actions. Each step stores what the task adapter reports (observations under the TaskSpec names, the pool
components, score, success) and the environment's own dense reward (`env_reward`, −distance to the goal).

    python -m crwm.trajectories.record --out crwm/data/trajectories
    python -m crwm.trajectories.record --out crwm/data/trajectories --report   # AUC per task and component
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from crwm.dataset import make_step_table, write_table

TASKS = ("FetchReach-v4", "FetchPush-v4", "FetchPickAndPlace-v4", "FetchLift-v4")
STEP = 0.05  # metres the mocap target moves per unit action (gymnasium-robotics Fetch)

# The environment's own dense reward, as reward code over the same observations.
ENV_DENSE_REWARD = {
    "FetchReach-v4": (
        "import numpy as np\n\n"
        "def compute_reward(grip_pos, goal_pos):\n"
        "    d = np.linalg.norm(grip_pos - goal_pos, axis=-1)\n"
        "    return -d, {'hand_goal_distance': -d}\n"
    ),
    "FetchPush-v4": (
        "import numpy as np\n\n"
        "def compute_reward(object_pos, goal_pos):\n"
        "    d = np.linalg.norm(object_pos - goal_pos, axis=-1)\n"
        "    return -d, {'object_goal_distance': -d}\n"
    ),
}
ENV_DENSE_REWARD["FetchPickAndPlace-v4"] = ENV_DENSE_REWARD["FetchLift-v4"] = ENV_DENSE_REWARD["FetchPush-v4"]


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-9 else np.zeros_like(v)


def _toward(pos: np.ndarray, target: np.ndarray, gain: float = 1.0) -> np.ndarray:
    return np.clip(gain * (target - pos) / STEP, -1.0, 1.0)


@dataclass
class State:
    """What a controller sees each step (positions in metres, world frame)."""

    t: int
    grip: np.ndarray  # the gripper
    mocap: np.ndarray  # the mocap target the gripper is welded to; it moves exactly by action·STEP
    obj: np.ndarray | None
    goal: np.ndarray


Controller = Callable[[State], np.ndarray]


def reach_controller(mode: str, rng: np.random.Generator) -> Controller:
    """Move the gripper to the goal; failure modes aim off the goal, stop early or wiggle around it."""
    offset = _unit(rng.normal(size=3)) * rng.uniform(0.07, 0.11)
    stop_at = rng.uniform(0.08, 0.16)
    amp, period = rng.uniform(0.07, 0.1), int(rng.integers(2, 4))
    stopped = [False]

    def act(s: State) -> np.ndarray:
        target = s.goal
        if mode == "offset_goal":
            target = s.goal + offset
        elif mode == "early_stop":
            if stopped[0] or np.linalg.norm(s.goal - s.grip) < stop_at:
                stopped[0] = True
                return np.zeros(4)
        elif mode == "wiggle" and np.linalg.norm(s.goal - s.grip) < 0.12:
            axis = np.array([1.0, 0.0, 0.0]) if (s.t // period) % 2 else np.array([0.0, 1.0, 0.0])
            target = s.goal + amp * axis * (1 if (s.t // (2 * period)) % 2 else -1)
            return np.r_[_toward(s.mocap, target, 1.0), 0.0]
        return np.r_[_toward(s.mocap, target, 0.8), 0.0]

    return act


def push_controller(mode: str, rng: np.random.Generator) -> Controller:
    """Get behind the block, lower the closed gripper, push it to the goal along a fixed direction."""
    side = _unit(np.r_[rng.normal(size=2), 0.0]) * rng.uniform(0.07, 0.1)
    past = rng.uniform(0.09, 0.14)
    stop_at = rng.uniform(0.08, 0.15)
    amp = rng.uniform(0.03, 0.05)
    phase = ["above"]
    line: list[np.ndarray] = []

    def act(s: State) -> np.ndarray:
        assert s.obj is not None
        goal = s.goal + (side if mode == "offset_goal" else 0.0)
        if not line:
            line.append(_unit(np.r_[(goal - s.obj)[:2], 0.0]))
        d = line[0]
        if mode == "push_past":
            goal = s.goal + d * past
        behind = s.obj - d * 0.06
        if phase[0] == "above":
            target = behind + np.array([0.0, 0.0, 0.1])
            if s.grip[2] < s.obj[2] + 0.045:  # rise before moving sideways, or the fingers sweep the block away
                target = np.r_[s.mocap[:2], target[2]]
            elif np.linalg.norm((target - s.grip)[:2]) < 0.01:
                phase[0] = "down"
            return np.r_[_toward(s.mocap, target), -1.0]
        if phase[0] == "down":
            target = np.r_[behind[:2], s.obj[2]]
            if abs(s.grip[2] - s.obj[2]) < 0.01:
                phase[0] = "push"
            return np.r_[_toward(s.mocap, target), -1.0]
        remaining = float(np.dot((goal - s.obj)[:2], d[:2]))
        if remaining > 0.04:  # re-aim while far; near the goal a fixed line keeps the push from flipping
            line[0] = d = _unit(np.r_[(goal - s.obj)[:2], 0.0])
        if mode == "early_stop" and np.linalg.norm((s.goal - s.obj)[:2]) < stop_at:
            phase[0] = "stopped"
        if phase[0] == "stopped" or remaining < 0.005:
            return np.r_[0.0, 0.0, 0.0, -1.0]
        # Steer the target onto the line through the block along d, and advance it at most 2 cm a step:
        # faster pushes fling or tip the block.
        off_line = (s.obj - s.grip) - np.dot(s.obj - s.grip, d) * d
        if mode == "wiggle":
            perp = np.array([-d[1], d[0], 0.0])
            off_line = off_line + perp * amp * (1 if s.t % 2 else -1)
        target = s.mocap + d * min(0.02, 0.5 * remaining) + 0.5 * off_line
        return np.r_[_toward(s.mocap, np.r_[target[:2], s.obj[2]]), -1.0]

    return act


def pick_place_controller(mode: str, rng: np.random.Generator) -> Controller:
    """Open above the block, descend, close, lift and carry it to the goal; failures drop, stop or wiggle."""
    offset = _unit(rng.normal(size=3)) * rng.uniform(0.07, 0.1)
    drop_after = rng.uniform(0.3, 0.7)
    stop_at = rng.uniform(0.09, 0.16)
    amp = rng.uniform(0.03, 0.05)
    phase = ["above"]
    closed_for = [0]
    carry_start: list[float | None] = [None]

    def act(s: State) -> np.ndarray:
        assert s.obj is not None
        goal = s.goal + (offset if mode == "offset_goal" else 0.0)
        if mode == "wiggle" and phase[0] in ("down", "close", "carry"):
            sign = 1 if s.t % 2 else -1
            target = s.obj + np.array([amp * sign, -amp * sign, 0.02])
            return np.r_[_toward(s.mocap, target, 1.0), float(sign)]
        if phase[0] == "above":
            target = s.obj + np.array([0.0, 0.0, 0.08])
            if np.linalg.norm((target - s.grip)[:2]) < 0.008:
                phase[0] = "down"
            return np.r_[_toward(s.mocap, target), 1.0]
        if phase[0] == "down":
            if abs(s.grip[2] - s.obj[2]) < 0.008:
                phase[0] = "close"
            return np.r_[_toward(s.mocap, s.obj), 1.0]
        if phase[0] == "close":
            closed_for[0] += 1
            if closed_for[0] >= 3:
                phase[0] = "carry"
                carry_start[0] = float(np.linalg.norm(goal - s.obj))
            return np.r_[0.0, 0.0, 0.0, -1.0]
        if phase[0] == "carry":
            remaining = np.linalg.norm(goal - s.obj)
            if mode == "drop" and remaining < drop_after * (carry_start[0] or 1.0):
                phase[0] = "dropped"
            if mode == "early_stop" and np.linalg.norm(s.goal - s.obj) < stop_at:
                phase[0] = "stopped"
            # Lift first so the block clears the table, then go straight to the goal.
            target = goal if s.grip[2] > min(goal[2], s.obj[2] + 0.05) - 0.01 else np.r_[s.mocap[:2], s.mocap[2] + 0.05]
            return np.r_[_toward(s.mocap, target), -1.0]
        if phase[0] == "dropped":
            return np.r_[0.0, 0.0, 0.0, 1.0]
        return np.r_[0.0, 0.0, 0.0, -1.0]

    return act


CONTROLLERS = {
    "FetchReach-v4": (reach_controller, ("offset_goal", "early_stop", "wiggle")),
    "FetchPush-v4": (push_controller, ("offset_goal", "push_past", "early_stop", "wiggle")),
    "FetchPickAndPlace-v4": (pick_place_controller, ("drop", "offset_goal", "early_stop", "wiggle")),
    "FetchLift-v4": (pick_place_controller, ("drop", "offset_goal", "early_stop", "wiggle")),
}


def rollout(task: str, mode: str, seed: int) -> list[dict]:
    """One episode of the scripted controller in `mode` ("scripted" or a failure mode), one dict per step."""
    from crwm.envs import get_adapter

    adapter = get_adapter(task)
    env = adapter.make_env()  # the environment's own (dense) reward
    _, info = env.reset(seed=seed)
    controller = CONTROLLERS[task][0](mode, np.random.default_rng(seed))
    steps = []
    for t in range(env.spec.max_episode_steps if env.spec and env.spec.max_episode_steps else 50):
        obs = info["obs"]
        # Feedback acts on the mocap target: the gripper follows it with a lag that makes feedback on the
        # gripper itself overshoot.
        state = State(t=t, grip=obs["grip_pos"], mocap=env.unwrapped.data.mocap_pos[0].copy(),
                      obj=obs.get("object_pos"), goal=obs["goal_pos"])
        action = np.clip(controller(state), -1.0, 1.0)
        _, reward, terminated, truncated, info = env.step(action)
        steps.append({"obs": info["obs"], "components": info["components"], "env_reward": float(reward),
                      "success": bool(info["success"]), "score": float(info["score"])})
        if terminated or truncated:
            break
    env.close()
    return steps


def record_task(task: str, n_success: int = 25, n_failure: int = 25, seed: int = 0,
                max_tries: int = 2000, log: Callable[[str], None] = print) -> pa.Table:
    """Episodes until `n_success` scripted successes and `n_failure` near-miss failures are in hand.

    Failure modes take turns; an episode whose outcome does not match its intent is discarded and counted.
    """
    _, modes = CONTROLLERS[task]
    kept: list[tuple[str, int, list[dict]]] = []
    wins = losses = discarded = 0
    mode_turn = 0
    for k in range(max_tries):
        if wins >= n_success and losses >= n_failure:
            break
        ep_seed = seed * 100_000 + k
        want_success = wins < n_success and (losses >= n_failure or k % 2 == 0)
        mode = "scripted" if want_success else modes[mode_turn % len(modes)]
        steps = rollout(task, mode, ep_seed)
        if steps[-1]["success"] == want_success:
            kept.append((mode, ep_seed, steps))
            wins, losses = wins + want_success, losses + (not want_success)
            mode_turn += not want_success
        else:
            discarded += 1
    else:
        raise RuntimeError(f"{task}: only {wins} successes and {losses} failures after {max_tries} episodes.")
    log(f"{task}: kept {wins} successes + {losses} failures, discarded {discarded} whose outcome missed the intent")
    return _table(task, kept)


def _table(task: str, kept: list[tuple[str, int, list[dict]]]) -> pa.Table:
    rows = [(mode, ep_seed, t, step) for mode, ep_seed, steps in kept for t, step in enumerate(steps)]
    table = make_step_table(
        task=[task] * len(rows),
        run_id=[mode for mode, _, _, _ in rows],
        episode=[ep_seed for _, ep_seed, _, _ in rows],
        t=[t for _, _, t, _ in rows],
        variables={c: np.array([s["components"][c] for *_, s in rows]) for c in rows[0][3]["components"]},
        score=[s["score"] for *_, s in rows],
        success=[s["success"] for *_, s in rows],
        observations={o: np.array([s["obs"][o] for *_, s in rows]) for o in rows[0][3]["obs"]},
    )
    return table.append_column("env_reward", pa.array([s["env_reward"] for *_, s in rows], pa.float64()))


def component_aucs(path: Path) -> dict[str, float]:
    """AUC of each recorded component's per-trajectory mean, signed by its pool sense (costs negated)."""
    import pyarrow.parquet as pq

    from crwm.dataset import VAR
    from crwm.offline.auc import rank_auc
    from crwm.pool import load_pool

    pool = load_pool()
    d = pq.read_table(path).to_pydict()
    keys = list(zip(d["run_id"], d["episode"], strict=True))
    index = {k: i for i, k in enumerate(dict.fromkeys(keys))}
    traj = np.array([index[k] for k in keys])
    t = np.asarray(d["t"])
    last = np.zeros(len(index), dtype=np.int64) - 1
    success = np.zeros(len(index), dtype=bool)
    for j, tt, s in zip(traj, t, d["success"], strict=True):
        if tt > last[j]:
            last[j], success[j] = tt, s
    steps = np.bincount(traj)
    out = {}
    for col in (c for c in d if c.startswith(VAR)):
        name = col[len(VAR):]
        sign = -1.0 if pool.get(name).sense == "cost" else 1.0
        out[name] = rank_auc(sign * np.bincount(traj, weights=np.asarray(d[col], float)) / steps, success)
    return out


def report(directory: Path) -> None:
    """Print, per task, the AUC of the environment's dense reward (scored in the sandbox) and of each component."""
    from crwm.tools.auc import evaluate_offline_auc

    for path in sorted(directory.glob("*.parquet")):
        task = path.stem
        r = evaluate_offline_auc(ENV_DENSE_REWARD[task], path.name, allowed_roots=[directory])
        print(f"{task}: env dense reward AUC {r.auc:.3f} [{r.ci_low:.3f}, {r.ci_high:.3f}] "
              f"({r.n_success}+{r.n_failure} trajectories, {r.n_pairs} pairs)")
        for name, auc in sorted(component_aucs(path).items(), key=lambda kv: -kv[1]):
            print(f"    {name:<26} {auc:.3f}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="directory for <task>.parquet step tables")
    parser.add_argument("--report", action="store_true",
                        help="do not record: print the AUCs of the step tables already in --out")
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    parser.add_argument("--n-success", type=int, default=25)
    parser.add_argument("--n-failure", type=int, default=25)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.report:
        report(args.out)
        return 0
    for task in args.tasks:
        table = record_task(task, args.n_success, args.n_failure, args.seed)
        path = write_table(table, args.out / f"{task}.parquet")
        print(f"  wrote {path} ({table.num_rows} steps, {path.stat().st_size / 1e3:.0f} kB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
