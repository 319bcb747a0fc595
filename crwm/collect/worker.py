"""The body of one collection run, executed in a worker process (local pool or Ray task)."""

from __future__ import annotations

import os
import socket
import time
import traceback
from pathlib import Path
from typing import Any

from crwm.collect.interventions import Intervention
from crwm.collect.manifest import RunRecord, run_paths, write_json_atomic, write_record
from crwm.dataset import write_table


def execute(
    intervention: dict[str, Any],
    steps: int,
    eval_episodes: int,
    ppo_overrides: dict[str, Any],
    out: str,
    attempt: int,
    errors: list[str],
    tensorboard: bool = False,
) -> dict[str, Any]:
    """Train and evaluate one intervention, write its step table and record; return the record.

    An exception inside the run is caught and recorded (status "failed"); a killed worker leaves
    only its `.running` marker, which the runner turns into a failed attempt.
    """
    iv = Intervention.from_dict(intervention)
    out_dir = Path(out)
    record_path, steps_path, marker = run_paths(out_dir, iv.run_id)
    write_json_atomic(
        marker, {"pid": os.getpid(), "host": socket.gethostname(), "attempt": attempt, "started": time.time()}
    )
    try:
        from crwm.rl.train import train_and_evaluate

        outcome = train_and_evaluate(
            iv.task,
            iv.weights,
            iv.seed,
            steps=steps,
            eval_episodes=eval_episodes,
            ppo_overrides=ppo_overrides,
            tensorboard_dir=out_dir / "tensorboard" if tensorboard else None,
            run_name=iv.run_id,
        )
        r = outcome.rollouts
        table = r.step_table(iv.task, iv.run_id)
        n = table.num_rows
        write_table(table, steps_path)
        record = RunRecord(
            run_id=iv.run_id,
            task=iv.task,
            status="done",
            attempts=attempt,
            errors=errors,
            fitness=outcome.fitness,
            summaries=outcome.summaries,
            train_steps=outcome.train_steps,
            train_seconds=outcome.train_seconds,
            eval_seconds=outcome.eval_seconds,
            eval_steps=n,
        )
    except Exception as e:  # a run's own failure is data for the record, not a reason to stop the job
        detail = "".join(traceback.format_exception_only(type(e), e)).strip()
        record = RunRecord(
            run_id=iv.run_id,
            task=iv.task,
            status="failed",
            attempts=attempt,
            errors=[*errors, f"attempt {attempt}: {detail}"],
        )
    write_record(out_dir, record)
    marker.unlink(missing_ok=True)
    return record.model_dump()
