"""Assemble a collection's done runs into the dataset: `macro.parquet` and `steps.parquet`."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from crwm.collect.interventions import Intervention
from crwm.collect.manifest import read_records, run_paths
from crwm.dataset import OBS, PRESENT, VAR, make_macro_table, make_step_table, write_table
from crwm.errors import DatasetError


@dataclass
class Assembled:
    macro_rows: int
    step_rows: int
    runs: int
    dropped_observations: list[str] = field(default_factory=list)


def _observation_columns(tables: list[pa.Table]) -> tuple[dict[str, int], list[str]]:
    """Observation columns whose width agrees across all runs; names whose width differs are dropped."""
    widths: dict[str, set[int]] = {}
    for t in tables:
        for name in t.column_names:
            if name.startswith(OBS):
                typ = t.schema.field(name).type
                widths.setdefault(name[len(OBS) :], set()).add(typ.list_size if pa.types.is_fixed_size_list(typ) else 0)
    keep = {n: next(iter(w)) for n, w in widths.items() if len(w) == 1}
    return keep, sorted(n for n, w in widths.items() if len(w) > 1)


def assemble(out: Path, interventions: list[Intervention]) -> Assembled:
    """Write the macro and step tables of every done run, in manifest order (atomically).

    Tasks with different components are zero-padded with `present.<variable>` False. An
    observation name whose shape differs between tasks (e.g. `action`) cannot share one column;
    it is left out of steps.parquet (and reported) but kept in each run's own step table.
    """
    records = read_records(out)
    done = [iv for iv in interventions if iv.run_id in records and records[iv.run_id].status == "done"]
    if not done:
        raise DatasetError(f"{str(out)!r} has no finished run yet; run `crwm collect run` first.")
    components = list(dict.fromkeys(c for iv in done for c in iv.weights))
    variables = list(dict.fromkeys(v for iv in done for v in records[iv.run_id].summaries))
    macro = make_macro_table(
        task=[iv.task for iv in done],
        spec_id=[iv.spec_id for iv in done],
        run_id=[iv.run_id for iv in done],
        seed=[iv.seed for iv in done],
        weights={c: [iv.weights.get(c) for iv in done] for c in components},
        fitness=[float(records[iv.run_id].fitness or 0.0) for iv in done],
        w_low=[iv.w_low for iv in done],
        w_high=[iv.w_high for iv in done],
        summaries={v: [records[iv.run_id].summaries.get(v) for iv in done] for v in variables},
    )
    tables = [pq.read_table(run_paths(out, iv.run_id)[1]) for iv in done]
    obs_keep, dropped = _observation_columns(tables)
    cols: dict[str, list[np.ndarray]] = {}
    for t in tables:
        n = t.num_rows
        for v in variables:
            has = VAR + v in t.column_names
            cols.setdefault(VAR + v, []).append(t.column(VAR + v).to_numpy() if has else np.zeros(n))
            cols.setdefault(PRESENT + v, []).append(np.full(n, has))
        for name, width in obs_keep.items():
            if OBS + name in t.column_names:
                col = t.column(OBS + name).combine_chunks()
                x = col.flatten().to_numpy().reshape(n, width) if width else col.to_numpy()
            else:
                x = np.zeros((n, width) if width else n)
            cols.setdefault(OBS + name, []).append(x)
    joined = {k: np.concatenate(v) for k, v in cols.items()}
    steps = make_step_table(
        task=[s for t in tables for s in t.column("task").to_pylist()],
        run_id=[s for t in tables for s in t.column("run_id").to_pylist()],
        episode=[x for t in tables for x in t.column("episode").to_pylist()],
        t=[x for t in tables for x in t.column("t").to_pylist()],
        variables={v: joined[VAR + v] for v in variables},
        present={v: joined[PRESENT + v] for v in variables},
        score=[x for t in tables for x in t.column("score").to_pylist()],
        success=[x for t in tables for x in t.column("success").to_pylist()],
        observations={n: joined[OBS + n] for n in obs_keep},
    )
    write_table(macro, out / "macro.parquet")
    write_table(steps, out / "steps.parquet")
    return Assembled(macro_rows=macro.num_rows, step_rows=steps.num_rows, runs=len(done), dropped_observations=dropped)


def sizes_note(a: Assembled) -> str:
    note = f"{a.runs} runs: macro.parquet {a.macro_rows} rows, steps.parquet {a.step_rows} rows"
    if a.dropped_observations:
        dropped = ", ".join(a.dropped_observations)
        note += f"; observations kept per run only (their shape differs by task): {dropped}"
    return note
