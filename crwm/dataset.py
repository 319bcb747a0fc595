"""The dataset schema: the step table (micro data, recorded trajectories) and the macro table (runs).

Step table, one row per step:
    task, run_id, episode, t           identify the step; transitions never cross (task, run_id, episode)
    obs.<name>                         an observation (float64, or a fixed-size list for vectors)
    var.<variable>                     the scalar value of a structural variable (pool component)
    present.<variable>                 whether the task has that variable (absent ones are zero-padded)
    score, success                     per-step progress or success in [0, 1], and success as a bool
Macro table, one row per RL run (one do-intervention on the reward weights):
    task, spec_id, run_id, seed        identify the run
    w.<component>                      the sampled weight (null when the component is not in the spec)
    fitness                            success rate or task progress of the trained policy, in [0, 1]
    w_low, w_high                      the range the weights were sampled from
    summary.<variable>                 mean of the variable over the run's evaluation episodes
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from crwm.errors import DatasetError

STEP_KEYS = ("task", "run_id", "episode", "t")
MACRO_KEYS = ("task", "spec_id", "run_id", "seed")
OBS, VAR, PRESENT, WEIGHT, SUMMARY = "obs.", "var.", "present.", "w.", "summary."
SCHEMA_KEY = b"crwm_schema"
STEP_SCHEMA, MACRO_SCHEMA = b"step/1", b"macro/1"


def _columns_with(table: pa.Table, prefix: str) -> list[str]:
    return [c[len(prefix) :] for c in table.column_names if c.startswith(prefix)]


def step_variables(table: pa.Table) -> list[str]:
    """The structural variables a step table carries, in column order."""
    return _columns_with(table, VAR)


def step_observations(table: pa.Table) -> list[str]:
    return _columns_with(table, OBS)


def macro_components(table: pa.Table) -> list[str]:
    return _columns_with(table, WEIGHT)


def macro_summaries(table: pa.Table) -> list[str]:
    return _columns_with(table, SUMMARY)


def make_step_table(
    task: Sequence[str],
    run_id: Sequence[str],
    episode: Sequence[int],
    t: Sequence[int],
    variables: Mapping[str, np.ndarray],
    score: Sequence[float],
    success: Sequence[bool],
    observations: Mapping[str, np.ndarray] | None = None,
    present: Mapping[str, np.ndarray] | None = None,
) -> pa.Table:
    """Build a validated step table. Vector observations of shape (n, k) become fixed-size lists."""
    n = len(task)
    cols: dict[str, pa.Array] = {
        "task": pa.array(task, pa.string()),
        "run_id": pa.array(run_id, pa.string()),
        "episode": pa.array(np.asarray(episode, dtype=np.int32)),
        "t": pa.array(np.asarray(t, dtype=np.int32)),
    }
    for name, values in (observations or {}).items():
        cols[OBS + name] = _vector_array(name, np.asarray(values, dtype=np.float64), n)
    for name, values in variables.items():
        cols[VAR + name] = pa.array(np.asarray(values, dtype=np.float64).reshape(n))
    for name in variables:
        mask = np.ones(n, bool) if present is None or name not in present else np.asarray(present[name], bool)
        cols[PRESENT + name] = pa.array(mask)
    cols["score"] = pa.array(np.asarray(score, dtype=np.float64))
    cols["success"] = pa.array(np.asarray(success, dtype=bool))
    table = pa.table(cols).replace_schema_metadata({SCHEMA_KEY: STEP_SCHEMA})
    validate_step_table(table)
    return table


def _vector_array(name: str, values: np.ndarray, n: int) -> pa.Array:
    if values.shape[0] != n:
        raise DatasetError(f"observation {name!r} has {values.shape[0]} rows, the table {n}; give one per step.")
    if values.ndim == 1:
        return pa.array(values)
    flat = values.reshape(n, -1)
    return pa.FixedSizeListArray.from_arrays(pa.array(flat.reshape(-1)), flat.shape[1])


def make_macro_table(
    task: Sequence[str],
    spec_id: Sequence[str],
    run_id: Sequence[str],
    seed: Sequence[int],
    weights: Mapping[str, Sequence[float | None]],
    fitness: Sequence[float],
    w_low: float | Sequence[float] = 0.0,
    w_high: float | Sequence[float] = 1.0,
    summaries: Mapping[str, Sequence[float | None]] | None = None,
) -> pa.Table:
    """Build a validated macro table; a weight of None means the component is not in that run's spec."""
    n = len(task)

    def full(v: float | Sequence[float]) -> np.ndarray:
        return np.full(n, v, dtype=np.float64) if np.isscalar(v) else np.asarray(v, dtype=np.float64)

    cols: dict[str, pa.Array] = {
        "task": pa.array(task, pa.string()),
        "spec_id": pa.array(spec_id, pa.string()),
        "run_id": pa.array(run_id, pa.string()),
        "seed": pa.array(np.asarray(seed, dtype=np.int64)),
    }
    for name, w in weights.items():
        cols[WEIGHT + name] = pa.array(list(w), pa.float64())
    cols["fitness"] = pa.array(np.asarray(fitness, dtype=np.float64))
    cols["w_low"] = pa.array(full(w_low))
    cols["w_high"] = pa.array(full(w_high))
    for name, s in (summaries or {}).items():
        cols[SUMMARY + name] = pa.array(list(s), pa.float64())
    table = pa.table(cols).replace_schema_metadata({SCHEMA_KEY: MACRO_SCHEMA})
    validate_macro_table(table)
    return table


def _require(table: pa.Table, names: Sequence[str], what: str) -> None:
    missing = [c for c in names if c not in table.column_names]
    if missing:
        raise DatasetError(f"{what} lacks the columns {missing}; add them (see crwm.dataset for the schema).")


def _finite(table: pa.Table, column: str, what: str) -> np.ndarray:
    col = table.column(column)
    if col.null_count:
        raise DatasetError(f"{what}: column {column!r} has {col.null_count} null values; fill or drop those rows.")
    x = col.to_numpy(zero_copy_only=False).astype(np.float64)
    bad = np.flatnonzero(~np.isfinite(x))
    if bad.size:
        raise DatasetError(
            f"{what}: column {column!r} has {bad.size} non-finite values (first at row {int(bad[0])}); "
            "fix or drop those rows."
        )
    return x


def validate_step_table(table: pa.Table) -> None:
    """Raise DatasetError naming the first problem: columns, types, ranges, duplicate steps."""
    what = "step table"
    _require(table, (*STEP_KEYS, "score", "success"), what)
    variables = step_variables(table)
    if not variables:
        raise DatasetError(f"{what} has no structural variable columns ('var.<name>'); add at least one.")
    _require(table, [PRESENT + v for v in variables], what)
    for v in variables:
        _finite(table, VAR + v, what)
    score = _finite(table, "score", what)
    if score.size and (score.min() < 0 or score.max() > 1):
        raise DatasetError(
            f"{what}: score must lie in [0, 1] (got {score.min():.3g}..{score.max():.3g}); "
            "normalize progress or use success."
        )
    keys = np.stack(
        [
            _codes(table.column("task")),
            _codes(table.column("run_id")),
            table.column("episode").to_numpy(zero_copy_only=False).astype(np.int64),
            table.column("t").to_numpy(zero_copy_only=False).astype(np.int64),
        ],
        axis=1,
    )
    if keys.shape[0] and np.unique(keys, axis=0).shape[0] != keys.shape[0]:
        raise DatasetError(f"{what} has duplicate (task, run_id, episode, t) rows; each step must appear once.")


def validate_macro_table(table: pa.Table) -> None:
    """Raise DatasetError naming the first problem of a macro table."""
    what = "macro table"
    _require(table, (*MACRO_KEYS, "fitness", "w_low", "w_high"), what)
    if not macro_components(table):
        raise DatasetError(f"{what} has no weight columns ('w.<component>'); add one per component.")
    _finite(table, "fitness", what)
    runs = table.column("run_id").to_pylist()
    if len(set(runs)) != len(runs):
        raise DatasetError(f"{what} has duplicate run_id values; each run must appear once.")


def _codes(col: pa.ChunkedArray) -> np.ndarray:
    return col.combine_chunks().dictionary_encode().indices.to_numpy(zero_copy_only=False).astype(np.int64)


def write_table(table: pa.Table, path: str | Path) -> Path:
    """Write a Parquet file atomically (temporary file in the same folder, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(fd)
    try:
        pq.write_table(table, tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def _read(path: str | Path, kind: bytes) -> pa.Table:
    p = Path(path)
    if not p.exists():
        raise DatasetError(f"dataset file {str(p)!r} does not exist; check the path.")
    try:
        table = pq.read_table(p)
    except (pa.ArrowInvalid, OSError) as e:
        raise DatasetError(f"{str(p)!r} is not a readable Parquet file ({e}).") from None
    found = (table.schema.metadata or {}).get(SCHEMA_KEY)
    if found is not None and found != kind:
        raise DatasetError(f"{str(p)!r} holds a {found.decode()} table, not {kind.decode()}; pass the other file.")
    return table


def read_step_table(path: str | Path) -> pa.Table:
    table = _read(path, STEP_SCHEMA)
    validate_step_table(table)
    return table


def read_macro_table(path: str | Path) -> pa.Table:
    table = _read(path, MACRO_SCHEMA)
    validate_macro_table(table)
    return table


@dataclass(frozen=True)
class Transitions:
    """Lagged pairs (s_{t-1}, s_t) of the structural variables.

    prev, next: (n, d) float64; mask: (n, d) bool, True where the task has the variable;
    task: (n,) int index into `tasks`; variables: the d names.
    """

    prev: np.ndarray
    next: np.ndarray
    mask: np.ndarray
    task: np.ndarray
    tasks: list[str]
    variables: list[str]


def transition_pairs(table: pa.Table, variables: Sequence[str] | None = None, with_score: bool = True) -> Transitions:
    """Consecutive steps of the same (task, run_id, episode), sorted by t; pairs never cross boundaries.

    With `with_score`, the `score` column is appended as the last variable (present everywhere).
    """
    validate_step_table(table)
    names = list(variables) if variables is not None else step_variables(table)
    unknown = [v for v in names if VAR + v not in table.column_names]
    if unknown:
        raise DatasetError(f"step table has no variables {unknown}; available: {step_variables(table)}.")
    task_codes = _codes(table.column("task"))
    run_codes = _codes(table.column("run_id"))
    ep = table.column("episode").to_numpy(zero_copy_only=False).astype(np.int64)
    t = table.column("t").to_numpy(zero_copy_only=False).astype(np.int64)
    order = np.lexsort((t, ep, run_codes, task_codes))
    cols = [table.column(VAR + v).to_numpy(zero_copy_only=False).astype(np.float64) for v in names]
    masks = [table.column(PRESENT + v).to_numpy(zero_copy_only=False).astype(bool) for v in names]
    if with_score:
        cols.append(table.column("score").to_numpy(zero_copy_only=False).astype(np.float64))
        masks.append(np.ones(table.num_rows, bool))
        names = [*names, "score"]
    S = np.stack(cols, axis=1)[order]
    M = np.stack(masks, axis=1)[order]
    same = (
        (task_codes[order][1:] == task_codes[order][:-1])
        & (run_codes[order][1:] == run_codes[order][:-1])
        & (ep[order][1:] == ep[order][:-1])
        & (t[order][1:] == t[order][:-1] + 1)
    )
    i = np.flatnonzero(same)
    tasks = table.column("task").combine_chunks().dictionary_encode().dictionary.to_pylist()
    return Transitions(
        prev=S[i], next=S[i + 1], mask=M[i] & M[i + 1], task=task_codes[order][i + 1], tasks=tasks, variables=names
    )
