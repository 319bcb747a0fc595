"""`evaluate_offline_auc` and `crwm auc` end to end: real trajectories, rewards run in the sandbox."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from crwm.cli import main
from crwm.dataset import write_table
from crwm.errors import InputError
from crwm.offline.auc import rank_auc
from crwm.trajectories.paths import fixture_dir
from crwm.trajectories.record import ENV_DENSE_REWARD

pytest.importorskip("crwm.sandbox", reason="rewards are scored only through the sandbox")
from crwm.tools.auc import evaluate_offline_auc  # noqa: E402

PUSH = "FetchPush-v4.parquet"

STAGED = """
import numpy as np

def compute_reward(grip_pos, object_pos, goal_pos, object_velp):
    reach = -np.linalg.norm(grip_pos - object_pos, axis=-1)
    place = -np.linalg.norm(object_pos - goal_pos, axis=-1)
    speed = np.linalg.norm(object_velp, axis=-1)
    return 0.2 * reach + place + 0.01 * speed, {"reach": reach, "place": place, "speed": speed}
"""


def per_trajectory(table, column: str) -> tuple[np.ndarray, np.ndarray]:
    """Mean of `column` and last-step success per (run_id, episode), computed without crwm."""
    d = table.select(["run_id", "episode", "t", column, "success"]).to_pydict()
    groups: dict[tuple[str, int], list[tuple[int, float, bool]]] = {}
    for run, ep, t, v, s in zip(d["run_id"], d["episode"], d["t"], d[column], d["success"], strict=True):
        groups.setdefault((run, ep), []).append((t, v, s))
    means = np.array([np.mean([v for _, v, _ in g]) for g in groups.values()])
    last = np.array([max(g)[2] for g in groups.values()])
    return means, last


@pytest.mark.parametrize("task", ["FetchReach-v4", "FetchPush-v4", "FetchPickAndPlace-v4", "FetchLift-v4"])
def test_env_dense_reward_scored_in_the_sandbox_matches_the_recorded_reward(task: str) -> None:
    report = evaluate_offline_auc(ENV_DENSE_REWARD[task], f"{task}.parquet", n_bootstrap=200)
    r, y = per_trajectory(pq.read_table(fixture_dir() / f"{task}.parquet"), "env_reward")
    assert (report.n_success, report.n_failure, report.n_pairs) == (25, 25, 625)
    assert report.auc == pytest.approx(rank_auc(r, y), abs=1e-12)
    assert sorted(t.mean_reward for t in report.trajectories) == pytest.approx(sorted(r), abs=1e-9)
    assert report.ci_low <= report.auc <= report.ci_high


def test_components_are_scored_separately_and_the_picture_is_written(tmp_path: Path) -> None:
    report = evaluate_offline_auc(STAGED, PUSH, n_bootstrap=300, seed=3, plot=tmp_path / "push.png",
                                  allowed_roots=[fixture_dir(), tmp_path])
    by = {c.name: c for c in report.components}
    assert set(by) == {"reach", "place", "speed"}
    place, y = per_trajectory(pq.read_table(fixture_dir() / PUSH), "env_reward")
    assert by["place"].auc == pytest.approx(rank_auc(place, y), abs=1e-12)
    assert all(c.ci_low <= c.auc <= c.ci_high for c in by.values())
    assert Path(report.plot).stat().st_size > 20_000
    again = evaluate_offline_auc(STAGED, PUSH, n_bootstrap=300, seed=3)
    assert (again.auc, again.ci_low, again.ci_high) == (report.auc, report.ci_low, report.ci_high)


def test_batch_size_does_not_change_the_result() -> None:
    a = evaluate_offline_auc(STAGED, PUSH, n_bootstrap=100)
    b = evaluate_offline_auc(STAGED, PUSH, n_bootstrap=100, batch_steps=97)
    assert a.auc == b.auc and [t.trajectory for t in a.trajectories] == [t.trajectory for t in b.trajectories]
    assert [t.mean_reward for t in a.trajectories] == pytest.approx(
        [t.mean_reward for t in b.trajectories], abs=1e-12)


def test_a_directory_of_several_tasks_needs_a_task() -> None:
    with pytest.raises(InputError, match="holds trajectories of 4 tasks.*pass task="):
        evaluate_offline_auc(STAGED, fixture_dir())
    assert evaluate_offline_auc(STAGED, fixture_dir(), task="FetchPush-v4", n_bootstrap=50).n_trajectories == 50


def test_nan_rewards_name_the_trajectories() -> None:
    code = (
        "import numpy as np\n\n"
        "def compute_reward(object_pos, goal_pos):\n"
        "    d = np.linalg.norm(object_pos - goal_pos, axis=-1)\n"
        "    return np.log(d - 0.04), {}\n"
    )
    with pytest.raises(InputError, match=r"NaN or inf on \d+ trajectories: FetchPush-v4/scripted/ep\d+"):
        evaluate_offline_auc(code, PUSH)


def test_constant_reward_is_half_with_a_warning() -> None:
    code = "def compute_reward(goal_pos):\n    return goal_pos[:, 0] * 0.0 + 1.0, {}\n"
    report = evaluate_offline_auc(code, PUSH, n_bootstrap=50)
    assert report.auc == 0.5 and any("does not distinguish" in w for w in report.warnings)


def test_only_successes_is_an_error_not_a_perfect_score(tmp_path: Path) -> None:
    table = pq.read_table(fixture_dir() / PUSH)
    write_table(table.filter(pc.equal(table.column("run_id"), "scripted")), tmp_path / "wins.parquet")
    with pytest.raises(InputError, match="all 25 trajectories are successes"):
        evaluate_offline_auc(STAGED, "wins.parquet", allowed_roots=[tmp_path])


def test_success_key_picks_another_column() -> None:
    # FetchReach's goal_reached is a 10 cm region: more trajectories end inside it than within 5 cm.
    code = ENV_DENSE_REWARD["FetchReach-v4"]
    plain = evaluate_offline_auc(code, "FetchReach-v4.parquet", n_bootstrap=50)
    wide = evaluate_offline_auc(code, "FetchReach-v4.parquet", success_key="goal_reached", n_bootstrap=50)
    assert plain.n_success == 25 and wide.n_success > 25 and wide.success_key == "goal_reached"
    with pytest.raises(InputError, match="success_key 'nope' is not a column"):
        evaluate_offline_auc(code, "FetchReach-v4.parquet", success_key="nope")


def test_paths_outside_the_allowed_roots_and_unknown_observations_are_refused(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="outside the allowed directories"):
        evaluate_offline_auc(STAGED, str(fixture_dir() / PUSH), allowed_roots=[tmp_path])
    with pytest.raises(InputError, match=r"reads \['fingertip_pos'\]"):
        evaluate_offline_auc("def compute_reward(fingertip_pos):\n    return fingertip_pos[:, 0], {}\n", PUSH)


def test_the_picture_is_written_only_inside_the_allowed_roots(tmp_path: Path) -> None:
    roots = [fixture_dir(), tmp_path]
    for plot in ("/etc/roc.png", fixture_dir() / "roc.png", tmp_path / ".." / "roc.png"):
        with pytest.raises(InputError, match="outside the writable allowed directories"):
            evaluate_offline_auc(STAGED, PUSH, plot=plot, allowed_roots=roots)
    assert not (fixture_dir() / "roc.png").exists()


def test_cli_prints_the_numbers_and_writes_plot_and_json(tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "reward.py").write_text(STAGED)
    rc = main(["auc", "reward.py", "--trajectories", PUSH, "--bootstrap", "200", "--json", "report.json"])
    out = capsys.readouterr().out
    assert rc == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert f"AUC of R̄ = {report['auc']:.3f}" in out and "625 pairs" in out and "place" in out
    assert (tmp_path / "reward.auc.png").exists()
    assert main(["auc", "missing.py", "--trajectories", PUSH]) == 2
