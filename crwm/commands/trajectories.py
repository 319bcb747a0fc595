"""`crwm trajectories info|convert`: inspect step tables and convert ManiSkill3, JSONL and NPZ recordings."""

from __future__ import annotations

import argparse
from pathlib import Path

from rich.console import Console
from rich.table import Table


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("trajectories", help="inspect and convert recorded trajectories")
    sub = p.add_subparsers(dest="action", required=True, metavar="ACTION")

    info = sub.add_parser("info", help="tasks, trajectories, successes and observations of step tables")
    info.add_argument("path", help="a step-table .parquet file or a directory of them (packaged names work)")
    info.add_argument("--success-key", default=None, help="column holding per-step success (default: success)")
    info.add_argument("--allow-dir", action="append", default=None, metavar="DIR",
                      help="allowed root for the path (default: the packaged trajectories and the current dir)")
    info.set_defaults(func=_info)

    conv = sub.add_parser("convert", help="convert a ManiSkill3 .h5(+.json), .jsonl or .npz file to a step table")
    conv.add_argument("source", type=Path)
    conv.add_argument("--out", type=Path, required=True, help="the .parquet step table to write")
    conv.add_argument("--format", choices=("maniskill", "jsonl", "npz"), default=None,
                      help="source format (default: from the suffix)")
    conv.add_argument("--task", default=None, help="task id (ManiSkill: default env_info.env_id)")
    conv.add_argument("--run-id", default=None, help="run id for every trajectory (default: the file stem)")
    conv.add_argument("--success-key", default="success", help="JSONL/NPZ field with the success label")
    conv.set_defaults(func=_convert)


def _info(args: argparse.Namespace) -> int:
    from crwm.trajectories.paths import step_table_files
    from crwm.trajectories.source import summarize

    files = step_table_files(args.path, args.allow_dir)
    summaries, widths, variables = summarize(files, success_key=args.success_key)
    console = Console()
    table = Table(title=f"{len(files)} step-table file(s) at {args.path}")
    for col in ("task", "trajectories", "successes", "failures", "steps"):
        table.add_column(col, justify="left" if col == "task" else "right")
    for s in summaries:
        table.add_row(s.task, str(s.trajectories), str(s.successes), str(s.trajectories - s.successes), str(s.steps))
    console.print(table)
    console.print("observations: " + ", ".join(f"{k}[{w}]" for k, w in widths.items()))
    console.print("variables: " + ", ".join(variables))
    return 0


def _convert(args: argparse.Namespace) -> int:
    from crwm.trajectories.convert import convert

    result = convert(args.source, args.out, fmt=args.format, task=args.task, run_id=args.run_id,
                     success_key=args.success_key)
    Console().print(
        f"wrote {result['path']}: {result['trajectories']} trajectories, {result['steps']} steps, "
        f"{result['successes']} successful (last step)"
    )
    return 0
