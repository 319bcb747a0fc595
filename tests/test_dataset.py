"""Step and macro tables: building, validation messages, atomic round trips and transition pairs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from crwm.dataset import (
    make_macro_table,
    make_step_table,
    read_macro_table,
    read_step_table,
    transition_pairs,
    write_table,
)
from crwm.errors import DatasetError


def steps(n_runs: int = 2, n_eps: int = 2, T: int = 4) -> pa.Table:
    rows = [(f"task{r % 2}", f"run{r}", e, t) for r in range(n_runs) for e in range(n_eps) for t in range(T)]
    n = len(rows)
    task, run, ep, t = zip(*rows, strict=True)
    step_index = np.arange(n, dtype=float)
    return make_step_table(
        task=task,
        run_id=run,
        episode=ep,
        t=t,
        variables={"hand_object_distance": step_index, "object_velocity": -step_index},
        present={"object_velocity": np.array([r[0] == "task0" for r in rows])},
        score=np.linspace(0, 1, n),
        success=np.zeros(n, bool),
        observations={"grip_pos": np.tile(step_index[:, None], (1, 3))},
    )


def test_step_table_round_trip(tmp_path: Path) -> None:
    table = steps()
    path = write_table(table, tmp_path / "d" / "steps.parquet")
    back = read_step_table(path)
    assert back.equals(table)
    assert back.schema.field("obs.grip_pos").type == pa.list_(pa.float64(), 3)
    assert not list(tmp_path.joinpath("d").glob(".steps.parquet.*"))  # no temporary file left behind


def test_transition_pairs_never_cross_episode_or_run() -> None:
    table = steps(n_runs=2, n_eps=2, T=4)
    tr = transition_pairs(table)
    assert tr.variables == ["hand_object_distance", "object_velocity", "score"]
    assert tr.prev.shape == (2 * 2 * 3, 3)  # 3 pairs per episode of 4 steps
    assert np.all(tr.next[:, 0] - tr.prev[:, 0] == 1)  # consecutive steps only
    assert tr.mask[:, 1].sum() == 2 * 3  # object_velocity present only in task0's run


def test_transition_pairs_skip_gaps_in_t() -> None:
    table = make_step_table(
        task=["a"] * 4,
        run_id=["r"] * 4,
        episode=[0] * 4,
        t=[0, 1, 3, 4],
        variables={"x": np.arange(4.0)},
        score=np.zeros(4),
        success=np.zeros(4, bool),
    )
    tr = transition_pairs(table, with_score=False)
    assert tr.prev[:, 0].tolist() == [0.0, 2.0]


def test_step_table_errors_name_the_problem() -> None:
    with pytest.raises(DatasetError, match="score must lie in"):
        make_step_table(["a"], ["r"], [0], [0], {"x": np.zeros(1)}, score=[3.0], success=[False])
    with pytest.raises(DatasetError, match="non-finite"):
        make_step_table(["a"], ["r"], [0], [0], {"x": np.array([np.nan])}, score=[0.0], success=[False])
    with pytest.raises(DatasetError, match="duplicate"):
        make_step_table(["a", "a"], ["r", "r"], [0, 0], [0, 0], {"x": np.zeros(2)}, score=[0, 0], success=[0, 0])
    with pytest.raises(DatasetError, match="no structural variable"):
        make_step_table(["a"], ["r"], [0], [0], {}, score=[0.0], success=[False])


def test_macro_table_round_trip_and_checks(tmp_path: Path) -> None:
    table = make_macro_table(
        task=["a", "a"],
        spec_id=["s", "s"],
        run_id=["r0", "r1"],
        seed=[0, 1],
        weights={"hand_object_distance": [0.2, 0.9], "object_velocity": [0.5, None]},
        fitness=[0.1, 0.8],
        summaries={"hand_object_distance": [0.3, 0.1]},
    )
    path = write_table(table, tmp_path / "macro.parquet")
    back = read_macro_table(path)
    assert back.column("w.object_velocity").to_pylist() == [0.5, None]
    with pytest.raises(DatasetError, match="not macro/1|holds a step/1"):
        write_table(steps(), tmp_path / "steps.parquet")
        read_macro_table(tmp_path / "steps.parquet")
    with pytest.raises(DatasetError, match="duplicate run_id"):
        make_macro_table(["a", "a"], ["s", "s"], ["r", "r"], [0, 1], {"x": [0.1, 0.2]}, fitness=[0, 1])
    with pytest.raises(DatasetError, match="does not exist"):
        read_macro_table(tmp_path / "nope.parquet")
