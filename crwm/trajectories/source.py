"""Stream step tables from Parquet in bounded batches, with trajectories keyed by (task, run_id, episode)."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from crwm.dataset import OBS, STEP_KEYS, VAR
from crwm.errors import DatasetError, InputError

DEFAULT_BATCH_STEPS = 262_144  # ≈ 25 MB per 3-vector observation at float64


@dataclass
class TrajectoryKeys:
    """A growing registry that numbers trajectories in the order they are first seen."""

    task: list[str] = field(default_factory=list)
    run_id: list[str] = field(default_factory=list)
    episode: list[int] = field(default_factory=list)
    _index: dict[tuple[str, str, int], int] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.task)

    def ids(self, task: pa.Array, run_id: pa.Array, episode: np.ndarray) -> np.ndarray:
        """The trajectory number of every row; Python work is per run of equal keys, not per row."""
        t_enc, r_enc = (pc.dictionary_encode(c) for c in (task, run_id))
        if isinstance(t_enc, pa.ChunkedArray):
            t_enc, r_enc = t_enc.combine_chunks(), r_enc.combine_chunks()
        triples = np.stack([
            t_enc.indices.to_numpy(zero_copy_only=False).astype(np.int64),
            r_enc.indices.to_numpy(zero_copy_only=False).astype(np.int64),
            np.asarray(episode, dtype=np.int64),
        ], axis=1)
        if triples.shape[0] == 0:
            return np.zeros(0, dtype=np.int64)
        # Step tables store a trajectory's steps together, so rows form a few runs of one key each.
        starts = np.flatnonzero(np.r_[True, (triples[1:] != triples[:-1]).any(axis=1)])
        if starts.size > triples.shape[0] // 8:
            uniq, inverse = np.unique(triples, axis=0, return_inverse=True)
            firsts, expand = uniq, lambda local: local[inverse.reshape(-1)]
        else:
            lengths = np.diff(np.r_[starts, triples.shape[0]])
            firsts, expand = triples[starts], lambda local: np.repeat(local, lengths)
        t_names, r_names = t_enc.dictionary.to_pylist(), r_enc.dictionary.to_pylist()
        local = np.empty(len(firsts), dtype=np.int64)
        for k, (ti, ri, ep) in enumerate(firsts.tolist()):
            key = (t_names[ti], r_names[ri], int(ep))
            gid = self._index.get(key)
            if gid is None:
                gid = self._index[key] = len(self.task)
                self.task.append(key[0])
                self.run_id.append(key[1])
                self.episode.append(key[2])
            local[k] = gid
        return expand(local)

    def name(self, i: int) -> str:
        return f"{self.task[i]}/{self.run_id[i]}/ep{self.episode[i]}"


@dataclass
class StepBatch:
    """A batch of steps: trajectory numbers, time index, per-step success and the requested observations."""

    trajectory: np.ndarray
    t: np.ndarray
    success: np.ndarray
    observations: dict[str, np.ndarray]

    def __len__(self) -> int:
        return int(self.t.size)


def column_to_numpy(col: pa.Array | pa.ChunkedArray) -> np.ndarray:
    """A numeric or fixed-size-list column as a float64 array of shape (n,) or (n, k)."""
    if isinstance(col, pa.ChunkedArray):
        col = col.combine_chunks()
    if pa.types.is_fixed_size_list(col.type):
        k = col.type.list_size
        return np.asarray(col.flatten().to_numpy(zero_copy_only=False), dtype=np.float64).reshape(len(col), k)
    if pa.types.is_list(col.type) or pa.types.is_large_list(col.type):
        lengths = pc.list_value_length(col).to_numpy(zero_copy_only=False)
        if lengths.size and (lengths != lengths[0]).any():
            raise DatasetError("a list column has rows of different lengths; store vectors with one fixed size.")
        k = int(lengths[0]) if lengths.size else 0
        return np.asarray(col.flatten().to_numpy(zero_copy_only=False), dtype=np.float64).reshape(len(col), k)
    return np.asarray(col.to_numpy(zero_copy_only=False), dtype=np.float64)


def success_column(schema: pa.Schema, success_key: str | None, where: str) -> str:
    """The column that holds per-step success: `success`, or the one `success_key` names."""
    if success_key is None:
        return "success"
    for name in (success_key, OBS + success_key, VAR + success_key):
        if name in schema.names:
            return name
    raise InputError(
        f"success_key {success_key!r} is not a column of {where}; use one of "
        f"{[n for n in schema.names if n not in STEP_KEYS]} or leave it unset for 'success'."
    )


def observation_names(schema: pa.Schema) -> list[str]:
    return [n[len(OBS) :] for n in schema.names if n.startswith(OBS)]


def check_step_schema(schema: pa.Schema, where: str) -> None:
    missing = [c for c in (*STEP_KEYS, "success") if c not in schema.names]
    if missing:
        raise DatasetError(
            f"{where} is not a step table: it lacks the columns {missing}. Convert it with "
            "`crwm trajectories convert` (ManiSkill .h5, JSONL or NPZ)."
        )


def tasks_by_file(files: Sequence[Path]) -> dict[Path, list[str]]:
    """The distinct tasks in each file, read from the task column only."""
    out: dict[Path, list[str]] = {}
    for f in files:
        pf = open_step_file(f)
        check_step_schema(pf.schema_arrow, str(f))
        seen: set[str] = set()
        for i in range(pf.num_row_groups):
            seen.update(pc.unique(pf.read_row_group(i, columns=["task"]).column(0)).to_pylist())
        out[f] = sorted(seen)
    return out


def open_step_file(f: Path) -> pq.ParquetFile:
    try:
        return pq.ParquetFile(f, pre_buffer=False)
    except (pa.ArrowInvalid, OSError) as e:
        raise DatasetError(f"{str(f)!r} is not a readable Parquet step table ({e}).") from None


def _bounded_batches(pf: pq.ParquetFile, columns: list[str], batch_steps: int) -> Iterator[pa.Table]:
    """Batches of `batch_steps` rows read one row group at a time.

    Arrow's whole-file batch iterator reads ahead over row groups (its peak grew with the file here);
    row group by row group, memory stays within one row group plus one batch.
    """
    buffer: list[pa.RecordBatch] = []
    rows = 0
    for i in range(pf.num_row_groups):
        for rb in pf.iter_batches(batch_size=batch_steps, row_groups=[i], columns=columns, use_threads=False):
            buffer.append(rb)
            rows += rb.num_rows
            while rows >= batch_steps:
                table = pa.Table.from_batches(buffer)
                yield table.slice(0, batch_steps).combine_chunks()
                rest = table.slice(batch_steps)
                buffer, rows = rest.to_batches(), rest.num_rows
    if rows:
        yield pa.Table.from_batches(buffer).combine_chunks()


def iter_step_batches(
    files: Sequence[Path],
    keys: TrajectoryKeys,
    observations: Sequence[str],
    success_key: str | None = None,
    task: str | None = None,
    batch_steps: int = DEFAULT_BATCH_STEPS,
) -> Iterator[StepBatch]:
    """Yield batches of at most `batch_steps` rows, reading only the columns needed.

    Memory is bounded by one batch plus one Parquet row group, whatever the size of the files; a
    trajectory may span batches.
    """
    for f in files:
        pf = open_step_file(f)
        schema = pf.schema_arrow
        check_step_schema(schema, str(f))
        missing = [o for o in observations if OBS + o not in schema.names]
        if missing:
            raise InputError(
                f"the reward reads {missing}, which {str(f)!r} does not record "
                f"(it has {observation_names(schema)}); use only those observation names."
            )
        succ = success_column(schema, success_key, str(f))
        columns = list(dict.fromkeys([*STEP_KEYS, succ, *(OBS + o for o in observations)]))
        for batch in _bounded_batches(pf, columns, batch_steps):
            if task is not None:
                batch = batch.filter(pc.equal(batch.column("task"), task))
                if batch.num_rows == 0:
                    continue
            episode = batch.column("episode").to_numpy(zero_copy_only=False)
            trajectory = keys.ids(batch.column("task"), batch.column("run_id"), episode)
            s = batch.column(succ)
            success = (s.to_numpy(zero_copy_only=False).astype(bool) if pa.types.is_boolean(s.type)
                       else column_to_numpy(s) > 0.5)
            yield StepBatch(
                trajectory=trajectory,
                t=batch.column("t").to_numpy(zero_copy_only=False).astype(np.int64),
                success=success,
                observations={o: column_to_numpy(batch.column(OBS + o)) for o in observations},
            )


@dataclass
class TaskSummary:
    """What one task's trajectories hold, as `crwm trajectories info` shows it."""

    task: str
    trajectories: int = 0
    successes: int = 0
    steps: int = 0


def summarize(files: Sequence[Path], success_key: str | None = None,
              batch_steps: int = DEFAULT_BATCH_STEPS) -> tuple[list[TaskSummary], dict[str, int], list[str]]:
    """Per-task counts (success = last step), observation widths and structural variables, streamed."""
    keys = TrajectoryKeys()
    last_t = np.zeros(0, dtype=np.int64)
    last_s = np.zeros(0, dtype=bool)
    count = np.zeros(0, dtype=np.int64)
    widths: dict[str, int] = {}
    variables: list[str] = []
    for f in files:
        schema = open_step_file(f).schema_arrow
        check_step_schema(schema, str(f))
        for name in observation_names(schema):
            typ = schema.field(OBS + name).type
            widths[name] = typ.list_size if pa.types.is_fixed_size_list(typ) else 1
        variables += [n[len(VAR):] for n in schema.names if n.startswith(VAR) and n[len(VAR):] not in variables]
        for b in iter_step_batches([f], keys, [], success_key=success_key, batch_steps=batch_steps):
            n = len(keys)
            if count.size < n:
                grow = n - count.size
                count, last_t = np.r_[count, np.zeros(grow, np.int64)], np.r_[last_t, np.full(grow, -1, np.int64)]
                last_s = np.r_[last_s, np.zeros(grow, bool)]
            count += np.bincount(b.trajectory, minlength=n)[:n]
            later = b.t > last_t[b.trajectory]
            # Rows are visited in order; a later row of the same trajectory overwrites an earlier one.
            order = np.lexsort((b.t, b.trajectory))
            idx = order[later[order]]
            last_t[b.trajectory[idx]] = b.t[idx]
            last_s[b.trajectory[idx]] = b.success[idx]
    summaries: dict[str, TaskSummary] = {}
    for i, task in enumerate(keys.task):
        s = summaries.setdefault(task, TaskSummary(task))
        s.trajectories += 1
        s.successes += int(last_s[i])
        s.steps += int(count[i])
    return sorted(summaries.values(), key=lambda s: s.task), widths, variables
