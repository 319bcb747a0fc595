"""Convert recorded trajectories into step tables: ManiSkill3 .h5 + .json, JSONL and NPZ.

Each source is read one trajectory at a time and written in row groups, so a large file never sits in
memory whole. What every converter writes per step: `task, run_id, episode, t`, `obs.<name>` for each
observation (plus `obs.action` where the source has actions), `success`, `score` (= success),
`var.success` (the pool's success indicator, so the table is a valid step table) and `env_reward`
where the source recorded a reward.

Success: a source's per-step success is kept as is. A source that labels whole trajectories only
gets that label on its last step and False before it, which is exactly what the evaluation reads
(success of a trajectory = success at its last step).
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from crwm.dataset import make_step_table
from crwm.errors import InputError

FORMATS = ("maniskill", "jsonl", "npz")


@dataclass
class Trajectory:
    """One trajectory: observations of shape (T, ...), per-step success (T,), optional rewards (T,)."""

    task: str
    run_id: str
    episode: int
    observations: dict[str, np.ndarray]
    success: np.ndarray
    reward: np.ndarray | None = None


def _steps(obs: Mapping[str, np.ndarray], where: str) -> int:
    lengths = {k: int(np.asarray(v).shape[0]) for k, v in obs.items()}
    if not lengths:
        raise InputError(f"{where} has no observations; record at least one.")
    if len(set(lengths.values())) != 1:
        raise InputError(f"{where}: observations have different lengths {lengths}; give one row per step.")
    return next(iter(lengths.values()))


def trajectory_table(tr: Trajectory) -> pa.Table:
    """The step table of one trajectory."""
    T = _steps(tr.observations, f"trajectory {tr.episode} of {tr.run_id!r}")
    success = np.asarray(tr.success, dtype=bool).reshape(-1)
    if success.size != T:
        raise InputError(f"trajectory {tr.episode}: {success.size} success values for {T} steps; give one per step.")
    table = make_step_table(
        task=[tr.task] * T, run_id=[tr.run_id] * T, episode=[tr.episode] * T, t=list(range(T)),
        variables={"success": success.astype(np.float64)}, score=success.astype(np.float64).tolist(),
        success=success.tolist(),
        observations={k: np.asarray(v, dtype=np.float64) for k, v in tr.observations.items()},
    )
    if tr.reward is not None:
        reward = np.asarray(tr.reward, dtype=np.float64).reshape(-1)
        if reward.size != T:
            raise InputError(f"trajectory {tr.episode}: {reward.size} rewards for {T} steps; give one per step.")
        table = table.append_column("env_reward", pa.array(reward))
    return table


def label_last_step(label: bool, T: int) -> np.ndarray:
    s = np.zeros(T, dtype=bool)
    s[-1] = bool(label)
    return s


def write_trajectories(trajectories: Iterator[Trajectory], out: str | Path, row_group_steps: int = 65_536) -> dict:
    """Write trajectories to one Parquet step table atomically; returns counts."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", dir=out.parent)
    os.close(fd)
    writer: pq.ParquetWriter | None = None
    pending: list[pa.Table] = []
    n_pending = n_traj = n_steps = n_success = 0
    seen: set[tuple[str, str, int]] = set()
    try:
        for tr in trajectories:
            key = (tr.task, tr.run_id, tr.episode)
            if key in seen:
                raise InputError(f"trajectory {key} appears twice in the source; give each a distinct episode id.")
            seen.add(key)
            table = trajectory_table(tr)
            if writer is None:
                writer = pq.ParquetWriter(tmp, table.schema)
            elif table.schema != writer.schema:
                table = _conform(table, writer.schema, tr)
            pending.append(table)
            n_pending += table.num_rows
            n_traj, n_steps, n_success = n_traj + 1, n_steps + table.num_rows, n_success + bool(tr.success[-1])
            if n_pending >= row_group_steps:
                writer.write_table(pa.concat_tables(pending))
                pending, n_pending = [], 0
        if writer is None:
            raise InputError("the source holds no trajectories; nothing to convert.")
        if pending:
            writer.write_table(pa.concat_tables(pending))
        writer.close()
        os.replace(tmp, out)
    finally:
        if writer is not None and writer.is_open:
            writer.close()
        if os.path.exists(tmp):
            os.unlink(tmp)
    return {"path": str(out), "trajectories": n_traj, "steps": n_steps, "successes": n_success}


def _conform(table: pa.Table, schema: pa.Schema, tr: Trajectory) -> pa.Table:
    if set(table.schema.names) != set(schema.names):
        raise InputError(
            f"trajectory {tr.episode} records {sorted(set(table.schema.names) ^ set(schema.names))} unlike the "
            "first trajectory; every trajectory of a file must record the same observations."
        )
    try:
        return table.select(schema.names).cast(schema)
    except (pa.ArrowInvalid, ValueError):
        raise InputError(
            f"trajectory {tr.episode} has observation shapes unlike the first trajectory's; keep shapes fixed."
        ) from None


# --- ManiSkill3: trajectory.h5 (groups traj_<id>) + trajectory.json (env_info, episodes) ------------

def _flatten_group(group: Any, prefix: str = "") -> dict[str, np.ndarray]:
    import h5py

    out: dict[str, np.ndarray] = {}
    for key in group:
        item = group[key]
        name = f"{prefix}_{key}" if prefix else key
        if isinstance(item, h5py.Group):
            out.update(_flatten_group(item, name))
        elif item.dtype.kind in "fiub":
            out[name] = np.asarray(item[()], dtype=np.float64)
    return out


def read_maniskill(h5_path: str | Path, json_path: str | Path | None = None, task: str | None = None,
                   run_id: str | None = None) -> Iterator[Trajectory]:
    """Trajectories of a ManiSkill3 recording, one episode at a time.

    `obs` (an array, or nested groups flattened to `agent_qpos`, `extra_tcp_pose`, …) holds T+1 entries
    (the reset observation first); step t pairs the observation after action t with `actions[t]`,
    `success[t]` and `rewards[t]`. Without per-step `success` the episode's `success` from the JSON
    labels its last step.
    """
    try:
        import h5py
    except ImportError:
        raise InputError("reading ManiSkill .h5 files needs h5py: pip install 'crwm[maniskill]' (or h5py).") from None

    h5_path = Path(h5_path)
    json_path = Path(json_path) if json_path is not None else h5_path.with_suffix(".json")
    if not json_path.exists():
        raise InputError(f"ManiSkill metadata {str(json_path)!r} not found; it sits next to the .h5 with the "
                         "same name, or pass it explicitly.")
    meta = json.loads(json_path.read_text())
    episodes = meta.get("episodes")
    if not isinstance(episodes, list):
        raise InputError(f"{str(json_path)!r} has no 'episodes' list; is it a ManiSkill trajectory JSON?")
    task = task or meta.get("env_info", {}).get("env_id")
    if not task:
        raise InputError(f"{str(json_path)!r} names no env_info.env_id; pass the task id.")
    run_id = run_id or h5_path.stem
    with h5py.File(h5_path, "r") as f:
        for ep in episodes:
            eid = int(ep["episode_id"])
            name = f"traj_{eid}"
            if name not in f:
                raise InputError(f"{str(h5_path)!r} lacks group {name!r} listed in the JSON; the pair does not match.")
            g = f[name]
            if "obs" not in g:
                raise InputError(f"{name} has no 'obs' (recorded with obs_mode='none'); replay it with state "
                                 "observations, e.g. `python -m mani_skill.trajectory.replay_trajectory -o state`.")
            obs = _flatten_group(g["obs"]) if isinstance(g["obs"], h5py.Group) else {
                "state": np.asarray(g["obs"][()], dtype=np.float64)}
            actions = np.asarray(g["actions"][()], dtype=np.float64) if "actions" in g else None
            T = int(actions.shape[0]) if actions is not None else _steps(obs, name) - 1
            obs = {k: (v[1:] if v.shape[0] == T + 1 else v) for k, v in obs.items()}
            if actions is not None:
                obs["action"] = actions
            if "success" in g:
                success = np.asarray(g["success"][()], dtype=bool).reshape(-1)
            elif "success" in ep:
                success = label_last_step(bool(ep["success"]), T)
            else:
                raise InputError(f"{name} records no success (neither per step in the .h5 nor in the JSON "
                                 "episode); record with an env whose info has 'success'.")
            reward = np.asarray(g["rewards"][()], dtype=np.float64) if "rewards" in g else None
            yield Trajectory(task, run_id, eid, obs, success, reward)


# --- JSONL: one trajectory per line ------------------------------------------------------------------

def read_jsonl(path: str | Path, task: str | None = None, run_id: str | None = None,
               success_key: str = "success") -> Iterator[Trajectory]:
    """One trajectory per line: {"observations": {name: [per-step values]}, "success": bool | [bool per step],
    optional "task", "run_id", "episode", "reward": [per step]}. Read line by line."""
    path = Path(path)
    with path.open() as fh:
        for lineno, line in enumerate(fh, start=1):
            if not line.strip():
                continue
            where = f"{path.name}:{lineno}"
            try:
                rec = json.loads(line)
            except json.JSONDecodeError as e:
                raise InputError(f"{where} is not JSON ({e.msg}); write one JSON object per line.") from None
            if not isinstance(rec, dict) or not isinstance(rec.get("observations"), dict):
                raise InputError(f"{where} lacks an 'observations' object {{name: [per-step values]}}.")
            obs = {k: np.asarray(v, dtype=np.float64) for k, v in rec["observations"].items()}
            T = _steps(obs, where)
            if success_key not in rec:
                raise InputError(f"{where} has no {success_key!r} field; add a bool (or one per step).")
            s = rec[success_key]
            success = label_last_step(bool(s), T) if isinstance(s, (bool, int, float)) else np.asarray(s, bool)
            t_task = rec.get("task", task)
            if not t_task:
                raise InputError(f"{where} names no task; add \"task\" to each line or pass the task id.")
            reward = np.asarray(rec["reward"], dtype=np.float64) if "reward" in rec else None
            yield Trajectory(str(t_task), str(rec.get("run_id", run_id or path.stem)),
                             int(rec.get("episode", lineno - 1)), obs, success, reward)


# --- NPZ: arrays with a leading trajectory axis ------------------------------------------------------

NPZ_RESERVED = ("success", "length", "episode", "reward")


def read_npz(path: str | Path, task: str | None = None, run_id: str | None = None,
             success_key: str = "success") -> Iterator[Trajectory]:
    """Arrays of shape (n_trajectories, T, ...) per observation; `success` (n,) or (n, T); optional
    `length` (n,) for padded trajectories, `episode` (n,), `reward` (n, T). Loaded without pickle."""
    if not task:
        raise InputError("an NPZ file carries no task id; pass it (e.g. --task FetchPush-v4).")
    path = Path(path)
    with np.load(path, allow_pickle=False) as z:
        if success_key not in z.files:
            raise InputError(f"{path.name} has no {success_key!r} array; add one bool per trajectory or per step.")
        success = np.asarray(z[success_key])
        names = [k for k in z.files if k not in (*NPZ_RESERVED, success_key)]
        obs = {k[len("obs."):] if k.startswith("obs.") else k: z[k] for k in names}
        n = success.shape[0]
        bad = {k: v.shape for k, v in obs.items() if v.ndim < 2 or v.shape[0] != n}
        if bad:
            raise InputError(f"{path.name}: arrays {bad} are not (n_trajectories={n}, T, ...); reshape them.")
        T = next(iter(obs.values())).shape[1]
        length = np.asarray(z["length"], dtype=np.int64) if "length" in z.files else np.full(n, T)
        episode = np.asarray(z["episode"], dtype=np.int64) if "episode" in z.files else np.arange(n)
        reward = np.asarray(z["reward"], dtype=np.float64) if "reward" in z.files else None
        for i in range(n):
            L = int(length[i])
            if not 0 < L <= T:
                raise InputError(f"{path.name}: length[{i}] = {L} is outside 1..{T}.")
            s = label_last_step(bool(success[i]), L) if success.ndim == 1 else success[i, :L].astype(bool)
            yield Trajectory(task, run_id or path.stem, int(episode[i]), {k: v[i, :L] for k, v in obs.items()}, s,
                             None if reward is None else reward[i, :L])


def detect_format(path: str | Path) -> str:
    suffix = Path(path).suffix.lower()
    found = {".h5": "maniskill", ".hdf5": "maniskill", ".jsonl": "jsonl", ".npz": "npz"}.get(suffix)
    if found is None:
        raise InputError(f"cannot tell the format of {str(path)!r} from its suffix; pass one of {FORMATS}.")
    return found


def convert(source: str | Path, out: str | Path, fmt: str | None = None, task: str | None = None,
            run_id: str | None = None, success_key: str = "success") -> dict:
    """Convert one source file into a step-table Parquet file."""
    fmt = fmt or detect_format(source)
    if fmt == "maniskill":
        trajectories = read_maniskill(source, task=task, run_id=run_id)
    elif fmt == "jsonl":
        trajectories = read_jsonl(source, task=task, run_id=run_id, success_key=success_key)
    elif fmt == "npz":
        trajectories = read_npz(source, task=task, run_id=run_id, success_key=success_key)
    else:
        raise InputError(f"unknown format {fmt!r}; choose one of {FORMATS}.")
    return write_trajectories(trajectories, out)
