"""Importer for the macro CSV released with the authors' Bi-DexHands prototype, onto our macro table.

Source columns: `score`, per task-specific component `r_<name>` (empty), `w_<name>` (the sampled
weight), `active_<name>` (0/1), and `env_id`, `seed`; no run id. What the importer does, and says:
- scores are kept as they are (they are not in [0, 1]: one task reaches 12.1);
- rows without a score are skipped and named;
- tasks whose score never varies are skipped with a warning (nothing can be learned from them);
- names are normalized onto the pool; where several raw components of one row map onto the same
  pool component, their weights are added, a cost (`_penalty`) counting negatively, because the
  reward then pushes that one quantity with their combined, signed weight; these merges are listed;
- a pool component the task never activates is absent (None); an inactive one in a row weighs 0.
"""

from __future__ import annotations

import csv
import hashlib
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa

from crwm.dataset import make_macro_table
from crwm.errors import DatasetError
from crwm.normalize import normalize_name

REQUIRED = ("score", "env_id", "seed")


@dataclass
class ImportReport:
    """The macro table plus everything the import changed or dropped, for the user to read."""

    table: pa.Table
    mapping: dict[str, str]
    skipped_rows: dict[str, list[int]] = field(default_factory=dict)
    skipped_tasks: dict[str, str] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    merged: dict[str, list[str]] = field(default_factory=dict)
    unmapped: list[str] = field(default_factory=list)

    @property
    def n_tasks(self) -> int:
        return len(set(self.table.column("task").to_pylist()))

    def lines(self) -> list[str]:
        out = [f"imported {self.table.num_rows} runs over {self.n_tasks} tasks"]
        for why, rows in self.skipped_rows.items():
            shown = ", ".join(map(str, rows[:10])) + (" ..." if len(rows) > 10 else "")
            out.append(f"skipped {len(rows)} rows ({why}): data rows {shown}")
        out += [f"skipped task {t}: {why}" for t, why in self.skipped_tasks.items()]
        out += [f"mapped onto {c}: {', '.join(raw)}" for c, raw in sorted(self.merged.items())]
        if self.unmapped:
            out.append(f"kept without a pool match (names as given): {', '.join(self.unmapped)}")
        return out + self.warnings


def _float(x: str) -> float | None:
    x = x.strip()
    if x == "":
        return None
    try:
        v = float(x)
    except ValueError:
        return None
    return v if np.isfinite(v) else None


def import_bidexhands(path: str | Path) -> ImportReport:
    """Read the CSV and return a validated macro table with a report of what was skipped and merged."""
    p = Path(path)
    if not p.is_file():
        raise DatasetError(f"BiDexHands macro file {str(p)!r} does not exist; pass the CSV path.")
    with p.open(newline="") as f:
        reader = csv.reader(f)
        try:
            header = next(reader)
        except StopIteration:
            raise DatasetError(
                f"{str(p)!r} is empty; expected a header with score, env_id, seed, w_<name>."
            ) from None
        rows = list(reader)
    missing = [c for c in REQUIRED if c not in header]
    raw = [c[2:] for c in header if c.startswith("w_")]
    if missing or not raw:
        raise DatasetError(
            f"{str(p)!r} lacks the columns {missing or ['w_<component>']}; "
            "the format is score, w_<name>, active_<name>, env_id, seed."
        )
    col = {c: i for i, c in enumerate(header)}
    names: dict[str, tuple[str, float]] = {}  # raw -> (pool name, +1 reward / -1 cost)
    unmapped = []
    for r in raw:
        m = normalize_name(r)
        if m.component is None:
            unmapped.append(r)
        names[r] = (m.component or r, -1.0 if m.sense_hint == "cost" else 1.0)

    def active(row: list[str], r: str) -> bool:
        key = f"active_{r}"
        return key not in col or _float(row[col[key]]) not in (None, 0.0)

    report_rows: dict[str, list[int]] = defaultdict(list)
    by_task: dict[str, list[int]] = defaultdict(list)
    for k, row in enumerate(rows, start=1):
        if len(row) != len(header):
            report_rows["wrong number of fields"].append(k)
        elif _float(row[col["score"]]) is None:
            report_rows["missing score"].append(k)
        else:
            by_task[row[col["env_id"]]].append(k)
    skipped_tasks: dict[str, str] = {}
    warnings: list[str] = []
    merged: dict[str, set[str]] = defaultdict(set)
    out: dict[str, list] = defaultdict(list)
    weights: dict[str, list[float | None]] = defaultdict(list)
    w_max = 0.0
    kept = 0
    for task, ks in sorted(by_task.items()):
        scores = np.array([_float(rows[k - 1][col["score"]]) for k in ks], float)
        if scores.std() == 0:
            skipped_tasks[task] = f"score is {scores[0]:g} in all {len(ks)} rows (zero variance)"
            continue
        zeros = float(np.mean(scores == 0))
        if zeros > 0.9:
            warnings.append(
                f"warning: task {task} has score 0 in {zeros:.0%} of its {len(ks)} rows; its prior is weak"
            )
        used = {names[r][0] for k in ks for r in raw if active(rows[k - 1], r)}
        for k in ks:
            row = rows[k - 1]
            w: dict[str, float] = defaultdict(float)
            for r in raw:
                if not active(row, r):
                    continue
                comp, sign = names[r]
                value = _float(row[col[f"w_{r}"]]) or 0.0
                w_max = max(w_max, abs(value))
                w[comp] += sign * value
                merged[comp].add(r)
            spec = ",".join(sorted(c for c in w))
            out["task"].append(task)
            out["spec"].append(f"{task}:{hashlib.sha1(spec.encode()).hexdigest()[:8]}")
            out["run"].append(f"{task}:row{k}")
            out["seed"].append(int(_float(row[col["seed"]]) or 0))
            out["fitness"].append(float(scores[ks.index(k)]))
            for comp in set(weights) | used:
                weights[comp].extend([None] * (kept - len(weights[comp])))
                weights[comp].append(w.get(comp, 0.0) if comp in used else None)
            kept += 1
    if not kept:
        raise DatasetError(f"{str(p)!r}: no task has a varying score; nothing to import.")
    for comp in weights:
        weights[comp].extend([None] * (kept - len(weights[comp])))
    table = make_macro_table(
        task=out["task"],
        spec_id=out["spec"],
        run_id=out["run"],
        seed=out["seed"],
        weights=dict(sorted(weights.items())),
        fitness=out["fitness"],
        w_low=0.0,
        w_high=w_max,
    )
    return ImportReport(
        table=table,
        mapping={r: c for r, (c, _) in names.items()},
        skipped_rows=dict(report_rows),
        skipped_tasks=skipped_tasks,
        warnings=warnings,
        merged={c: sorted(rs) for c, rs in merged.items() if len(rs) > 1},
        unmapped=unmapped,
    )
