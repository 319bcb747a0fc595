"""`crwm auc reward.py --trajectories PATH`: offline AUC of a reward on recorded successes and failures."""

from __future__ import annotations

import argparse
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from crwm.errors import InputError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("auc", help="offline AUC of a reward on recorded successful vs failed trajectories")
    p.add_argument("reward", type=Path, help="Python file defining compute_reward")
    p.add_argument("--trajectories", required=True,
                   help="step-table .parquet file or directory (packaged: e.g. FetchPush-v4.parquet)")
    p.add_argument("--task", default=None, help="which task, when the trajectories hold several")
    p.add_argument("--success-key", default=None, help="column holding per-step success (default: success)")
    p.add_argument("--bootstrap", type=int, default=1000, help="bootstrap resamples per class (default 1000)")
    p.add_argument("--confidence", type=float, default=0.95)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--plot", type=Path, default=None,
                   help="ROC + histogram PNG (default: <reward stem>.auc.png in the current directory)")
    p.add_argument("--no-plot", action="store_true", help="write no PNG")
    p.add_argument("--json", type=Path, default=None, help="also write the full report as JSON here")
    p.add_argument("--allow-dir", action="append", default=None, metavar="DIR",
                   help="allowed root for trajectory paths (default: the packaged trajectories and the current dir)")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from crwm.tools.auc import evaluate_offline_auc
    from crwm.trajectories.paths import default_roots, step_table_files
    from crwm.trajectories.source import open_step_file

    if not args.reward.is_file():
        raise InputError(f"reward file {str(args.reward)!r} does not exist; pass a .py file with compute_reward.")
    code = args.reward.read_text()
    plot = None if args.no_plot else (args.plot or Path(f"{args.reward.stem}.auc.png"))
    roots = args.allow_dir
    if args.plot is not None:
        # A path typed on one's own command line is allowed; the default roots stay for the trajectories.
        roots = [*(roots or default_roots()), args.plot.expanduser().resolve().parent]
    files = step_table_files(args.trajectories, roots)
    total = sum(open_step_file(f).metadata.num_rows for f in files)
    console = Console()
    with Progress(TextColumn("scoring steps"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                  console=console, transient=True) as bar:
        job = bar.add_task("score", total=total)
        report = evaluate_offline_auc(
            code, args.trajectories, success_key=args.success_key, task=args.task, allowed_roots=roots,
            n_bootstrap=args.bootstrap, confidence=args.confidence, seed=args.seed, plot=plot,
            progress=lambda n: bar.advance(job, n),
        )
    pct = round(100 * report.confidence)
    console.print(
        f"[bold]{report.task}[/]: AUC of R̄ = [bold]{report.auc:.3f}[/] ({pct}% CI {report.ci_low:.3f}–"
        f"{report.ci_high:.3f}, {report.n_bootstrap} resamples per class, seed {report.seed})\n"
        f"{report.n_success} successful × {report.n_failure} failed = {report.n_pairs} pairs, "
        f"{report.n_steps} steps; mean R̄ {report.mean_reward_success:.4g} (success) vs "
        f"{report.mean_reward_failure:.4g} (failure)"
    )
    if report.components:
        table = Table(title="components (AUC of each term's per-trajectory mean)")
        for col in ("component", "AUC", f"{pct}% CI", "mean success", "mean failure", "note"):
            table.add_column(col)
        for c in sorted(report.components, key=lambda c: -abs((c.auc if c.auc is not None else 0.5) - 0.5)):
            ci = f"{c.ci_low:.3f}–{c.ci_high:.3f}" if c.ci_low is not None else "—"
            table.add_row(c.name, f"{c.auc:.3f}" if c.auc is not None else "—", ci,
                          f"{c.mean_success:.4g}" if c.mean_success is not None else "—",
                          f"{c.mean_failure:.4g}" if c.mean_failure is not None else "—", c.note or "")
        console.print(table)
    for w in report.warnings:
        console.print(f"[yellow]warning:[/] {w}", highlight=False)
    if report.plot:
        console.print(f"plot: {report.plot}")
    if args.json:
        args.json.write_text(report.model_dump_json(indent=1))
        console.print(f"report: {args.json}")
    return 0
