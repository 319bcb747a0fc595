"""Trajectory sources: allowed-root paths, converters (ManiSkill3 h5+json, JSONL, NPZ), streaming, fixtures."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from crwm.dataset import read_step_table
from crwm.errors import InputError
from crwm.task import get_task
from crwm.trajectories.convert import convert
from crwm.trajectories.paths import fixture_dir, resolve_path, step_table_files
from crwm.trajectories.source import TrajectoryKeys, iter_step_batches, summarize

FIXTURE_TASKS = ("FetchReach-v4", "FetchPush-v4", "FetchPickAndPlace-v4", "FetchLift-v4")


# --- allowed roots ---------------------------------------------------------------------------------

def test_relative_paths_resolve_against_the_roots_in_order(tmp_path: Path) -> None:
    (tmp_path / "a.parquet").write_bytes(b"x")
    assert resolve_path("a.parquet", [tmp_path]) == (tmp_path / "a.parquet").resolve()
    assert resolve_path("FetchPush-v4.parquet") == (fixture_dir() / "FetchPush-v4.parquet").resolve()


def test_paths_outside_the_roots_are_refused(tmp_path: Path) -> None:
    inside, outside = tmp_path / "allowed", tmp_path / "secret"
    inside.mkdir()
    outside.mkdir()
    (outside / "steps.parquet").write_bytes(b"x")
    (inside / "link.parquet").symlink_to(outside / "steps.parquet")
    for path in (outside / "steps.parquet", "../secret/steps.parquet", "link.parquet", "/etc/passwd"):
        with pytest.raises(InputError, match="outside the allowed directories"):
            resolve_path(path, [inside])
    with pytest.raises(InputError, match="does not exist in any allowed directory"):
        resolve_path("nope.parquet", [inside])


def test_a_directory_names_its_step_tables_and_rejects_links_out(tmp_path: Path) -> None:
    inside, outside = tmp_path / "allowed", tmp_path / "secret"
    inside.mkdir()
    outside.mkdir()
    (outside / "x.parquet").write_bytes(b"x")
    with pytest.raises(InputError, match="holds no step-table files"):
        step_table_files(inside, [inside])
    (inside / "x.parquet").symlink_to(outside / "x.parquet")
    with pytest.raises(InputError, match="outside the allowed directories"):
        step_table_files(inside, [inside])


# --- converters --------------------------------------------------------------------------------------

def _write_maniskill(tmp_path: Path, per_step_success: bool) -> Path:
    """A recording laid out as ManiSkill3's RecordEpisode writes it: traj_<id> groups + a JSON of episodes."""
    import h5py

    rng = np.random.default_rng(0)
    h5 = tmp_path / "trajectory.state_dict.pd_ee_delta_pos.physx_cpu.h5"
    episodes = []
    with h5py.File(h5, "w") as f:
        for eid, (T, ok) in enumerate([(5, True), (7, False), (4, True)]):
            g = f.create_group(f"traj_{eid}")
            obs = g.create_group("obs")
            obs.create_group("agent").create_dataset("qpos", data=rng.normal(size=(T + 1, 9)).astype(np.float32))
            extra = obs.create_group("extra")
            extra.create_dataset("tcp_pose", data=rng.normal(size=(T + 1, 7)).astype(np.float32))
            extra.create_dataset("goal_pos", data=np.tile(np.arange(3.0), (T + 1, 1)))
            g.create_dataset("actions", data=rng.normal(size=(T, 4)).astype(np.float32))
            g.create_dataset("terminated", data=np.r_[np.zeros(T - 1, bool), [ok]])
            g.create_dataset("truncated", data=np.r_[np.zeros(T - 1, bool), [not ok]])
            if per_step_success:
                g.create_dataset("success", data=np.r_[np.zeros(T - 1, bool), [ok]])
            g.create_dataset("rewards", data=np.linspace(0, 1, T).astype(np.float32))
            episodes.append({"episode_id": eid, "episode_seed": 100 + eid, "control_mode": "pd_ee_delta_pos",
                             "elapsed_steps": T, "reset_kwargs": {"seed": 100 + eid}, "success": ok})
    meta = {"env_info": {"env_id": "PickCube-v1", "max_episode_steps": 50,
                         "env_kwargs": {"obs_mode": "state_dict", "control_mode": "pd_ee_delta_pos"}},
            "episodes": episodes}
    h5.with_suffix(".json").write_text(json.dumps(meta))
    return h5


@pytest.mark.parametrize("per_step_success", [True, False])
def test_maniskill_h5_and_json_convert_to_a_step_table(tmp_path: Path, per_step_success: bool) -> None:
    import h5py

    h5 = _write_maniskill(tmp_path, per_step_success)
    out = convert(h5, tmp_path / "steps.parquet")
    assert out == {"path": str(tmp_path / "steps.parquet"), "trajectories": 3, "steps": 16, "successes": 2}
    table = read_step_table(tmp_path / "steps.parquet")
    assert set(table.column("task").to_pylist()) == {"PickCube-v1"}
    names = [c for c in table.column_names if c.startswith("obs.")]
    assert names == ["obs.agent_qpos", "obs.extra_goal_pos", "obs.extra_tcp_pose", "obs.action"]
    ep1 = table.filter(np.asarray(table.column("episode")) == 1)
    with h5py.File(h5) as f:
        # Step t carries the observation after action t: obs[1:], aligned with actions[t] and rewards[t].
        qpos = np.asarray(ep1.column("obs.agent_qpos").to_pylist())
        np.testing.assert_allclose(qpos, f["traj_1/obs/agent/qpos"][1:], rtol=1e-6)
        np.testing.assert_allclose(np.asarray(ep1.column("obs.action").to_pylist()), f["traj_1/actions"][()],
                                   rtol=1e-6)
        np.testing.assert_allclose(ep1.column("env_reward").to_numpy(), f["traj_1/rewards"][()], rtol=1e-6)
    last = {e: s for e, s in zip(table.column("episode").to_pylist(), table.column("success").to_pylist(),
                                 strict=True)}
    assert last == {0: True, 1: False, 2: True}


def test_maniskill_without_observations_says_how_to_replay(tmp_path: Path) -> None:
    import h5py

    h5 = _write_maniskill(tmp_path, True)
    with h5py.File(h5, "a") as f:
        del f["traj_0/obs"]
    with pytest.raises(InputError, match="replay_trajectory -o state"):
        convert(h5, tmp_path / "steps.parquet")


def test_jsonl_converts_line_by_line_with_trajectory_or_step_labels(tmp_path: Path) -> None:
    src = tmp_path / "runs.jsonl"
    lines = [
        {"task": "FetchReach-v4", "episode": 7, "success": True, "reward": [0.5, 0.6],
         "observations": {"grip_pos": [[0, 0, 0], [1, 1, 1]], "goal_pos": [[1, 1, 1], [1, 1, 1]]}},
        {"task": "FetchReach-v4", "episode": 8, "success": [False, True, False], "reward": [0.1, 0.2, 0.3],
         "observations": {"grip_pos": [[0, 0, 0]] * 3, "goal_pos": [[1, 1, 1]] * 3}},
    ]
    src.write_text("\n".join(json.dumps(x) for x in lines) + "\n\n")
    assert convert(src, tmp_path / "s.parquet")["successes"] == 1
    t = read_step_table(tmp_path / "s.parquet")
    assert t.column("success").to_pylist() == [False, True, False, True, False]
    assert t.column("obs.grip_pos").type.list_size == 3
    assert t.column("env_reward").to_pylist() == [0.5, 0.6, 0.1, 0.2, 0.3]
    del lines[0]["reward"]
    src.write_text("\n".join(json.dumps(x) for x in lines))
    with pytest.raises(InputError, match=r"trajectory 8 records \['env_reward'\] unlike the first"):
        convert(src, tmp_path / "mixed.parquet")
    src.write_text('{"task": "x", "observations": {"a": [1, 2]}}\n{oops\n')
    with pytest.raises(InputError, match="runs.jsonl:1 has no 'success' field"):
        convert(src, tmp_path / "bad.parquet")
    assert not (tmp_path / "bad.parquet").exists()


def test_npz_converts_padded_trajectories_without_pickle(tmp_path: Path) -> None:
    src = tmp_path / "runs.npz"
    grip = np.arange(2 * 4 * 3, dtype=float).reshape(2, 4, 3)
    np.savez(src, grip_pos=grip, success=np.array([True, False]), length=np.array([4, 2]))
    out = convert(src, tmp_path / "s.parquet", task="FetchReach-v4")
    assert (out["trajectories"], out["steps"], out["successes"]) == (2, 6, 1)
    t = read_step_table(tmp_path / "s.parquet")
    np.testing.assert_array_equal(np.asarray(t.column("obs.grip_pos").to_pylist())[4:], grip[1, :2])
    with pytest.raises(InputError, match="carries no task id"):
        convert(src, tmp_path / "s2.parquet")
    np.savez(src, grip_pos=np.array([object()] * 2, dtype=object), success=np.array([True, False]))
    with pytest.raises(ValueError, match="allow_pickle"):
        convert(src, tmp_path / "s3.parquet", task="FetchReach-v4")


# --- streaming ------------------------------------------------------------------------------------------

def test_batches_of_any_size_see_every_step_once() -> None:
    files = step_table_files("FetchPush-v4.parquet")
    whole = read_step_table(files[0])
    for batch_steps in (37, 1000, 100_000):
        keys = TrajectoryKeys()
        sums = np.zeros(60)
        n = 0
        for b in iter_step_batches(files, keys, ["grip_pos"], batch_steps=batch_steps):
            assert len(b) <= batch_steps and b.observations["grip_pos"].shape == (len(b), 3)
            sums[: len(keys)] += np.bincount(b.trajectory, weights=b.observations["grip_pos"][:, 2],
                                             minlength=len(keys))[: len(keys)]
            n += len(b)
        assert n == whole.num_rows and len(keys) == 50
        z = np.asarray(whole.column("obs.grip_pos").to_pylist())[:, 2]
        assert sums.sum() == pytest.approx(z.sum())


def test_missing_observation_is_named_with_what_there_is() -> None:
    with pytest.raises(InputError, match=r"reads \['fingertip_pos'\].*it has \['grip_pos'"):
        list(iter_step_batches(step_table_files("FetchReach-v4.parquet"), TrajectoryKeys(), ["fingertip_pos"]))


# --- the packaged real trajectories ----------------------------------------------------------------------

def test_fixtures_are_small_valid_and_balanced() -> None:
    files = sorted(fixture_dir().glob("*.parquet"))
    assert [f.stem for f in files] == sorted(FIXTURE_TASKS)
    assert sum(f.stat().st_size for f in files) <= 5_000_000
    summaries, _, _ = summarize(files)
    assert [(s.trajectories, s.successes) for s in summaries] == [(50, 25)] * 4
    for f in files:
        table = read_step_table(f)
        spec = get_task(f.stem) if f.stem in {t for t in FIXTURE_TASKS if t != "FetchLift-v4"} else None
        if spec is not None:
            recorded = {c[4:] for c in table.column_names if c.startswith("obs.")}
            assert set(spec.observation_space) <= recorded


@pytest.mark.parametrize("task", FIXTURE_TASKS)
def test_fixture_success_and_dense_reward_agree_with_the_physics(task: str) -> None:
    table = pq.read_table(fixture_dir() / f"{task}.parquet")
    achieved = "grip_pos" if task == "FetchReach-v4" else "object_pos"
    a = np.asarray(table.column(f"obs.{achieved}").to_pylist())
    g = np.asarray(table.column("obs.goal_pos").to_pylist())
    d = np.linalg.norm(a - g, axis=1)
    np.testing.assert_allclose(table.column("env_reward").to_numpy(), -d, atol=1e-9)
    np.testing.assert_array_equal(table.column("success").to_numpy(), d < 0.05)
    # Near misses, not random flailing: every failure is a named mode of the scripted controller.
    runs = set(table.column("run_id").to_pylist())
    assert "scripted" in runs and runs - {"scripted"} <= {"offset_goal", "early_stop", "wiggle", "push_past", "drop"}


def test_cli_info_and_convert(tmp_path: Path, capsys, monkeypatch) -> None:
    from crwm.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["trajectories", "info", "FetchPush-v4.parquet"]) == 0
    out = capsys.readouterr().out
    assert "FetchPush-v4" in out and "object_pos[3]" in out and "2500" in out
    src = tmp_path / "runs.npz"
    np.savez(src, grip_pos=np.zeros((3, 5, 3)), success=np.array([True, False, True]))
    assert main(["trajectories", "convert", "runs.npz", "--out", "steps.parquet", "--task", "FetchReach-v4"]) == 0
    assert "3 trajectories, 15 steps, 2 successful" in capsys.readouterr().out
    assert main(["trajectories", "info", "steps.parquet"]) == 0
    assert main(["trajectories", "info", "/etc"]) == 2
