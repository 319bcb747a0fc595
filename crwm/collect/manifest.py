"""The collection manifest and per-run records: what a job is, and which runs are done, failed or running.

Layout of a collection directory:
    manifest.json              the job's parameters and every intervention (written once)
    runs/<run_id>.json         a run's record (status done|failed, fitness, summaries, attempts, errors)
    runs/<run_id>.steps.parquet  its evaluation rollouts as a step table
    runs/<run_id>.running      written while a worker holds the run (pid, attempt, start time)
    macro.parquet, steps.parquet  the assembled dataset (crwm.dataset schemas)
Every file is written atomically (temporary file, then rename), so a killed job leaves no partial file.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pydantic import BaseModel, Field

from crwm import __version__
from crwm.atomic import atomic_path
from crwm.collect.interventions import Intervention
from crwm.errors import InputError

MANIFEST = "manifest.json"
RUNS = "runs"
FORMAT_VERSION = 1


class Job(BaseModel):
    """The parameters that define a collection; a rerun must give the same ones."""

    tasks: list[str]
    n_configs: int
    seed: int
    w_low: float
    w_high: float
    steps: dict[str, int] = Field(description="PPO training steps per run, by task.")
    eval_episodes: dict[str, int]
    ppo_overrides: dict[str, Any] = Field(default_factory=dict)


class RunRecord(BaseModel):
    run_id: str
    task: str
    status: str  # "done" or "failed"
    attempts: int
    errors: list[str] = Field(default_factory=list)
    fitness: float | None = None
    summaries: dict[str, float] = Field(default_factory=dict)
    train_steps: int = 0
    train_seconds: float = 0.0
    eval_seconds: float = 0.0
    eval_steps: int = 0


def write_json_atomic(path: Path, obj: Any) -> None:
    with atomic_path(path) as tmp, open(tmp, "w") as f:
        json.dump(obj, f, indent=1, sort_keys=True)


def run_paths(out: Path, run_id: str) -> tuple[Path, Path, Path]:
    """(record, steps, running-marker) paths of a run."""
    base = out / RUNS / run_id
    return (
        base.with_name(run_id + ".json"),
        base.with_name(run_id + ".steps.parquet"),
        base.with_name(run_id + ".running"),
    )


def create_or_check(out: Path, job: Job, interventions: list[Intervention], command: str) -> None:
    """Write the manifest of a new job, or check that an existing one describes the same job."""
    path = out / MANIFEST
    if path.exists():
        old = read_manifest(out)
        if Job.model_validate(old["job"]) != job:
            raise InputError(
                f"{str(out)!r} already holds a different collection ({old['job']}); rerun with the same "
                "arguments to resume it, or pass another --out."
            )
        return
    write_json_atomic(
        path,
        {
            "format_version": FORMAT_VERSION,
            "crwm_version": __version__,
            "command": command,
            "job": job.model_dump(),
            "interventions": [i.to_dict() for i in interventions],
        },
    )


def read_manifest(out: Path) -> dict[str, Any]:
    path = out / MANIFEST
    if not path.exists():
        raise InputError(f"{str(out)!r} has no {MANIFEST}; pass a directory made by `crwm collect run`.")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise InputError(f"{str(path)!r} is not valid JSON ({e}); it was not written by crwm.") from None


def manifest_interventions(manifest: dict[str, Any]) -> list[Intervention]:
    return [Intervention.from_dict(d) for d in manifest["interventions"]]


def read_records(out: Path) -> dict[str, RunRecord]:
    """Every run record under runs/, by run id."""
    records: dict[str, RunRecord] = {}
    for p in sorted((out / RUNS).glob("*.json")):
        rec = RunRecord.model_validate_json(p.read_text())
        records[rec.run_id] = rec
    return records


def write_record(out: Path, record: RunRecord) -> None:
    write_json_atomic(run_paths(out, record.run_id)[0], record.model_dump())


def running_markers(out: Path) -> dict[str, dict[str, Any]]:
    """Runs a worker has claimed and not finished (also left behind by a killed job)."""
    found: dict[str, dict[str, Any]] = {}
    for p in (out / RUNS).glob("*.running"):
        try:
            found[p.name[: -len(".running")]] = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError):
            continue
    return found
