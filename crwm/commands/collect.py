"""`crwm collect`: run a resumable data collection, show its status, list the tasks with adapters."""

from __future__ import annotations

import argparse
import os
import socket
import statistics
from pathlib import Path

from rich.console import Console
from rich.table import Table


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("collect", help="collect macro/micro data by training PPO on sampled reward weights")
    sub = p.add_subparsers(dest="collect_command", required=True, metavar="SUBCOMMAND")

    run = sub.add_parser("run", help="run or resume a collection into --out")
    run.add_argument("--tasks", required=True, help="comma-separated task ids (see `crwm collect tasks`)")
    run.add_argument("--n-configs", type=int, default=30, help="weight vectors per task (default 30)")
    run.add_argument("--steps", type=int, default=None, help="PPO training steps per run (default: per task)")
    run.add_argument("--eval-episodes", type=int, default=None, help="evaluation episodes per run (default: per task)")
    run.add_argument("--seed", type=int, default=0, help="seed of the weight and run-seed streams")
    run.add_argument("--w-low", type=float, default=0.0, help="lower end of the uniform weight range")
    run.add_argument("--w-high", type=float, default=1.0, help="upper end of the uniform weight range")
    run.add_argument("--ppo", action="append", metavar="KEY=VALUE", help="override a PPO hyper-parameter (repeat)")
    run.add_argument("--workers", type=int, default=2, help="runs in flight at once (default 2)")
    run.add_argument("--backend", choices=("pool", "ray"), default="pool", help="local process pool or Ray tasks")
    run.add_argument(
        "--address",
        default=None,
        help="Ray cluster address (default: a local instance); --out must be on storage every node mounts",
    )
    run.add_argument("--tensorboard", action="store_true", help="write TensorBoard logs under OUT/tensorboard")
    run.add_argument("--out", required=True, help="collection directory (created, or resumed when it exists)")
    run.set_defaults(func=_run)

    status = sub.add_parser("status", help="runs done, failed, running and pending; fitness spread per task")
    status.add_argument("out", help="a collection directory")
    status.add_argument("--plot", default=None, metavar="PNG", help="also draw the fitness spread per task")
    status.set_defaults(func=_status)

    tasks = sub.add_parser("tasks", help="the registered tasks with their components")
    tasks.set_defaults(func=_tasks)


def _run(args: argparse.Namespace) -> int:
    from crwm.collect import collect, make_job
    from crwm.collect.assemble import sizes_note
    from crwm.rl.config import parse_overrides

    console = Console(stderr=True)
    tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
    job = make_job(
        tasks,
        args.n_configs,
        seed=args.seed,
        steps=args.steps,
        eval_episodes=args.eval_episodes,
        w_low=args.w_low,
        w_high=args.w_high,
        ppo_overrides=parse_overrides(args.ppo),
    )
    report, assembled = collect(
        args.out,
        job,
        backend=args.backend,
        workers=args.workers,
        address=args.address,
        tensorboard=args.tensorboard,
        console=console,
    )
    console.print(
        f"{len(report.done)} runs done, {len(report.failed)} failed, {report.skipped} already done; "
        f"{report.train_steps:,} PPO steps in {report.wall_seconds:.1f}s "
        f"({report.train_steps / max(report.wall_seconds, 1e-9):,.0f} steps/s)",
        highlight=False,
    )
    if assembled is not None:
        from crwm.collect.manifest import read_records
        from crwm.collect.plot import plot_fitness

        console.print(f"{args.out}: {sizes_note(assembled)}", highlight=False)
        records = [r for r in read_records(Path(args.out)).values() if r.status == "done"]
        by_task = {t: [float(r.fitness or 0.0) for r in records if r.task == t] for t in job.tasks}
        console.print(f"fitness spread: {plot_fitness(by_task, Path(args.out) / 'fitness.png', title=args.out)}")
    for rec in report.failed:
        console.print(f"[red]failed[/] {rec.run_id}: {'; '.join(rec.errors)}", highlight=False)
    return 1 if report.failed else 0


def _status(args: argparse.Namespace) -> int:
    from crwm.collect.manifest import manifest_interventions, read_manifest, read_records, running_markers

    out = Path(args.out)
    manifest = read_manifest(out)
    interventions = manifest_interventions(manifest)
    records = read_records(out)
    running = running_markers(out)
    by_task: dict[str, list[float]] = {}
    table = Table(title=f"collection {out}")
    table.add_column("task", no_wrap=True)
    for col in ("runs", "done", "failed", "running", "pending", "F min", "F median", "F max"):
        table.add_column(col, justify="right")
    table.caption = "F: fitness of the done runs"
    for task in manifest["job"]["tasks"]:
        ids = [iv.run_id for iv in interventions if iv.task == task]
        done = [records[i] for i in ids if i in records and records[i].status == "done"]
        failed = [i for i in ids if i in records and records[i].status == "failed" and i not in running]
        live = [
            i for i in ids if i in running and _alive(running[i]) and not (i in records and records[i].status == "done")
        ]
        fit = [r.fitness for r in done if r.fitness is not None]
        by_task[task] = fit
        spread = [f"{min(fit):.3f}", f"{statistics.median(fit):.3f}", f"{max(fit):.3f}"] if fit else ["-"] * 3
        pending = len(ids) - len(done) - len(failed) - len(live)
        table.add_row(task, str(len(ids)), str(len(done)), str(len(failed)), str(len(live)), str(pending), *spread)
    console = Console()
    console.print(table)
    assembled = (out / "macro.parquet").exists() and (out / "steps.parquet").exists()
    console.print(f"dataset: {'macro.parquet + steps.parquet present' if assembled else 'not assembled yet'}")
    if args.plot:
        from crwm.collect.plot import plot_fitness

        console.print(f"fitness spread drawn in {plot_fitness(by_task, args.plot, title=str(out))}")
    return 0


def _alive(marker: dict) -> bool:
    """Whether a run's worker still exists (unknown on another host: counted as running)."""
    if marker.get("host") != socket.gethostname():
        return True
    try:
        os.kill(int(marker["pid"]), 0)
    except ProcessLookupError:
        return False
    except (PermissionError, KeyError, ValueError):
        return True
    return True


def _tasks(args: argparse.Namespace) -> int:
    from crwm.envs import ADAPTERS
    from crwm.pool import load_pool
    from crwm.rl.config import load_task_config

    pool = load_pool()
    table = Table(title="tasks with simulator adapters")
    for col in ("task", "simulator env", "steps", "fitness", "components (+ reward, - cost)"):
        table.add_column(col)
    for task_id, cls in ADAPTERS.items():
        adapter = cls()
        config = load_task_config(task_id)
        comps = ", ".join(("+" if pool.get(c).sense == "reward" else "-") + c for c in adapter.spec.components)
        table.add_row(task_id, cls.env_id, str(config.steps), config.fitness, comps)
    Console().print(table)
    return 0
