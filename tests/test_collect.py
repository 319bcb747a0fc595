"""Collection end to end on real simulators: tiny PPO runs, resume after kill -9, Ray matches the pool."""

from __future__ import annotations

import fcntl
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from crwm.cli import main
from crwm.collect import collect, make_job, read_records, sample_interventions
from crwm.collect.manifest import run_paths
from crwm.collect.runners import interleaved
from crwm.dataset import read_macro_table, read_step_table, transition_pairs
from crwm.errors import InputError
from crwm.rl.config import parse_overrides

pytest.importorskip("stable_baselines3")

TASKS = ["Reacher-v5", "FetchReach-v4"]
# 1024 PPO steps per run (two rollouts of 4 envs x 128 steps), 2 evaluation episodes.
TINY = dict(steps=1024, eval_episodes=2, ppo_overrides={"n_steps": 128, "batch_size": 128})


def tiny_job(tasks: list[str] = TASKS, n_configs: int = 2, **kw):
    return make_job(tasks, n_configs, seed=7, **{**TINY, **kw})


@pytest.fixture(scope="module")
def pool_collection(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("pool")
    report, assembled = collect(out, tiny_job(), backend="pool", workers=2)
    assert not report.failed and len(report.done) == 4 and assembled is not None
    return out


def test_interventions_are_seeded_uniform_and_independent_per_task() -> None:
    a = sample_interventions(["Reacher-v5", "Pusher-v5"], 30, seed=1, w_low=0.2, w_high=0.6)
    b = sample_interventions(["Pusher-v5"], 30, seed=1, w_low=0.2, w_high=0.6)
    assert len(a) == 60 and len({i.run_id for i in a}) == 60
    assert [i.weights for i in a if i.task == "Pusher-v5"] == [i.weights for i in b]
    W = np.array([list(i.weights.values()) for i in a if i.task == "Reacher-v5"])
    assert W.min() >= 0.2 and W.max() <= 0.6 and W.std() > 0.05
    assert sample_interventions(["Reacher-v5"], 3, seed=2) != sample_interventions(["Reacher-v5"], 3, seed=3)
    with pytest.raises(InputError, match="w_low < w_high"):
        sample_interventions(["Reacher-v5"], 3, w_low=1.0, w_high=1.0)
    with pytest.raises(InputError, match="KEY=VALUE"):
        parse_overrides(["n_step=3"])
    # runs are scheduled config-major, so a stopped job has covered every task
    order = [i.run_id for i in interleaved(a)][:4]
    assert [r.split(".")[0] for r in order] == ["Reacher-v5", "Pusher-v5", "Reacher-v5", "Pusher-v5"]


def test_tiny_collection_writes_a_valid_dataset(pool_collection: Path) -> None:
    macro = read_macro_table(pool_collection / "macro.parquet")
    steps = read_step_table(pool_collection / "steps.parquet")
    assert macro.num_rows == 4 and sorted(set(macro.column("task").to_pylist())) == sorted(TASKS)
    fitness = np.array(macro.column("fitness").to_pylist())
    assert ((fitness >= 0) & (fitness <= 1)).all()
    # Reacher has joint_velocity, FetchReach does not: null weight there, zero-padded and masked in steps.
    tasks = macro.column("task").to_pylist()
    w = macro.column("w.joint_velocity").to_pylist()
    assert all((x is None) == (t == "FetchReach-v4") for x, t in zip(w, tasks, strict=True))
    present = np.array(steps.column("present.joint_velocity").to_pylist())
    step_tasks = np.array(steps.column("task").to_pylist())
    assert present[step_tasks == "Reacher-v5"].all() and not present[step_tasks == "FetchReach-v4"].any()
    # 2 episodes x (50 steps + the reset state) per run
    assert steps.num_rows == 4 * 2 * 51
    manifest = json.loads((pool_collection / "manifest.json").read_text())
    assert manifest["job"]["steps"] == {"Reacher-v5": 1024, "FetchReach-v4": 1024}
    for rec in read_records(pool_collection).values():
        assert rec.status == "done" and rec.train_steps == 1024 and rec.attempts == 1
    tr = transition_pairs(steps)
    assert tr.variables[-1] == "score" and tr.prev.shape[0] == 4 * 2 * 50


def test_rerun_skips_done_runs_and_refuses_another_job(pool_collection: Path) -> None:
    before = {p.name: p.stat().st_mtime_ns for p in (pool_collection / "runs").glob("*.json")}
    report, _ = collect(pool_collection, tiny_job(), workers=2)
    assert report.skipped == 4 and not report.done
    assert before == {p.name: p.stat().st_mtime_ns for p in (pool_collection / "runs").glob("*.json")}
    with pytest.raises(InputError, match="different collection"):
        collect(pool_collection, tiny_job(n_configs=3), workers=2)
    with open(pool_collection / ".lock", "w") as held:  # as a second driver would find it
        fcntl.flock(held, fcntl.LOCK_EX)
        with pytest.raises(InputError, match="another `crwm collect run`"):
            collect(pool_collection, tiny_job(), workers=2)


def test_status_and_tasks_commands(
    pool_collection: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("COLUMNS", "200")  # rich tables fold long task ids in narrow captures
    png = tmp_path / "fitness.png"
    assert main(["collect", "status", str(pool_collection), "--plot", str(png)]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"
    out = capsys.readouterr().out
    assert "Reacher-v5" in out and "macro.parquet + steps.parquet present" in out
    assert main(["collect", "tasks"]) == 0
    assert "FetchLift-v4" in capsys.readouterr().out


def test_killed_worker_is_recorded_and_its_run_retried(tmp_path: Path) -> None:
    job = tiny_job(["Reacher-v5"], n_configs=2)
    first = sample_interventions(job.tasks, 2, job.seed)[0].run_id
    marker = run_paths(tmp_path, first)[2]

    def kill_when_running() -> None:
        deadline = time.time() + 120
        while time.time() < deadline:
            if marker.exists():
                try:
                    os.kill(json.loads(marker.read_text())["pid"], signal.SIGKILL)
                    return
                except (ValueError, KeyError):
                    pass
            time.sleep(0.05)

    killer = threading.Thread(target=kill_when_running)
    killer.start()
    report, assembled = collect(tmp_path, job, workers=1, tensorboard=True)
    killer.join()
    assert list((tmp_path / "tensorboard").rglob("events.out.tfevents.*"))
    rec = read_records(tmp_path)[first]
    assert rec.status == "done" and rec.attempts == 2
    assert "worker process died" in rec.errors[0]
    assert len(report.done) == 2 and assembled is not None and assembled.macro_rows == 2


def test_a_run_that_raises_is_recorded_retried_once_and_reported(tmp_path: Path) -> None:
    job = tiny_job(["Reacher-v5"], n_configs=1, ppo_overrides={"net_arch": "not-a-list"})
    report, assembled = collect(tmp_path, job, workers=1)
    assert assembled is None and not report.done
    (rec,) = report.failed
    assert rec.status == "failed" and rec.attempts == 2 and len(rec.errors) == 2
    assert all("attempt" in e and "Error" in e for e in rec.errors)
    assert read_records(tmp_path)[rec.run_id].errors == rec.errors


def test_resume_after_the_whole_job_is_killed(tmp_path: Path) -> None:
    script = (
        "from crwm.collect import collect, make_job\n"
        "if __name__ == '__main__':\n"
        f"    collect({str(tmp_path)!r}, make_job(['Reacher-v5'], 2, seed=7, steps=1024, eval_episodes=2,"
        " ppo_overrides={'n_steps': 128, 'batch_size': 128}), workers=1)\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", script],
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=os.environ.copy(),
    )
    try:
        deadline = time.time() + 150
        while time.time() < deadline and not any((tmp_path / "runs").glob("*.json")):
            time.sleep(0.1)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the driver and its worker, mid-run
        proc.wait()
    done = {k: v for k, v in read_records(tmp_path).items() if v.status == "done"}
    assert len(done) == 1, "the job should have been killed after its first run"
    mtimes = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "runs").glob("*.json")}
    assert not (tmp_path / "macro.parquet").exists()

    report, assembled = collect(tmp_path, make_job(["Reacher-v5"], 2, seed=7, **TINY), workers=1)
    assert report.skipped == 1 and len(report.done) == 1
    (name,) = [f"{k}.json" for k in done]
    assert (tmp_path / "runs" / name).stat().st_mtime_ns == mtimes[name]
    assert assembled is not None and read_macro_table(tmp_path / "macro.parquet").num_rows == 2
    assert not list((tmp_path / "runs").glob("*.running"))


def test_ray_backend_gives_the_same_rows_as_the_pool(pool_collection: Path, tmp_path: Path) -> None:
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        # Each task draws its own weights and seeds, so a Reacher-only job repeats the pool's Reacher runs.
        report, _ = collect(tmp_path, tiny_job(["Reacher-v5"]), backend="ray", workers=2)
    finally:
        ray.shutdown()
    assert len(report.done) == 2 and not report.failed
    for name in ("macro.parquet", "steps.parquet"):
        pool = pq.read_table(pool_collection / name)
        pool = pool.filter(pc.equal(pool.column("task"), "Reacher-v5"))
        ray_rows = pq.read_table(tmp_path / name)
        common = [c for c in pool.column_names if c in ray_rows.column_names]
        assert {"fitness", "score", "var.hand_goal_distance"} & set(common)
        assert ray_rows.num_rows == pool.num_rows > 0
        for col in common:
            assert ray_rows.column(col).to_pylist() == pool.column(col).to_pylist(), (name, col)
