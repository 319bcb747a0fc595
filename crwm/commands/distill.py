"""`crwm distill DATA --out crwm.json`: distill a CRWM from a dataset, or a prior from a BiDexHands CSV."""

from __future__ import annotations

import argparse
import json
import shlex
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from crwm.artifact import Provenance
from crwm.distill.optimize import DistillConfig
from crwm.distill.run import distill_tables, read_dataset
from crwm.distill.scoring import DEFAULT_EDGE_SCORE, EDGE_SCORES
from crwm.errors import InputError
from crwm.graph import CausalGraph
from crwm.prior import DEFAULT_PROVIDER, PriorContext, get_provider, provider_names
from crwm.task import list_tasks

ABLATIONS = ("static", "no_prior", "hard_mask", "no_dag")
TRUTH_FILE = "truth.json"  # written next to generated datasets; marks them synthetic


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "distill",
        help="distill a CRWM artifact from a dataset folder (steps.parquet + macro.parquet)",
        description="Distill a Causal Reward World Model: prior from the macro table, then the joint "
        "optimization (EMD + soft fusion + DAGMA h, augmented Lagrangian) on the step table. "
        "Given a BiDexHands macro CSV instead, estimate and print the prior only.",
    )
    p.add_argument("data", help="dataset folder, or a BiDexHands macro CSV for a prior-only run")
    p.add_argument("--out", help="where to write the artifact JSON (required for a dataset folder)")
    p.add_argument(
        "--prior",
        default=DEFAULT_PROVIDER,
        help=f"prior provider: {', '.join(provider_names())}; checkpoint plug-ins take a folder, "
        f"e.g. avici:/path (default {DEFAULT_PROVIDER})",
    )
    p.add_argument("--ablation", nargs="*", default=[], choices=ABLATIONS, help="the paper's ablations")
    p.add_argument("--gamma", type=float, default=1.0, help="soft fusion weight (default 1.0)")
    p.add_argument("--outer", type=int, default=DistillConfig.outer, help="ALM outer iterations")
    p.add_argument(
        "--inner", type=int, default=DistillConfig.inner, help="optimizer steps per outer iteration"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads (1 is fastest on small machines)")
    p.add_argument("--edge-score", default=DEFAULT_EDGE_SCORE, choices=EDGE_SCORES)
    p.add_argument(
        "--prior-scale", default="sign", choices=("sign", "raw"), help="how M_prior gets magnitudes"
    )
    p.add_argument(
        "--synthetic", action="store_true", help=f"mark the artifact synthetic (automatic with {TRUTH_FILE})"
    )
    p.add_argument("--fresh", action="store_true", help="ignore a checkpoint left by an interrupted run")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _command(args: argparse.Namespace) -> str:
    parts = ["crwm", "distill", str(args.data)]
    if args.out:
        parts += ["--out", str(args.out)]
    defaults = {
        "prior": DEFAULT_PROVIDER,
        "gamma": 1.0,
        "outer": DistillConfig.outer,
        "inner": DistillConfig.inner,
        "seed": 0,
        "edge_score": DEFAULT_EDGE_SCORE,
        "prior_scale": "sign",
    }
    for key, default in defaults.items():
        if getattr(args, key) != default:
            parts += [f"--{key.replace('_', '-')}", str(getattr(args, key))]
    if args.ablation:
        parts += ["--ablation", *args.ablation]
    if args.synthetic:
        parts.append("--synthetic")
    return shlex.join(parts)


def config_from(args: argparse.Namespace) -> DistillConfig:
    abl = set(args.ablation)
    prior = "none" if "no_prior" in abl or args.prior == "none" else "hard" if "hard_mask" in abl else "soft"
    return DistillConfig(
        gamma=args.gamma,
        outer=args.outer,
        inner=args.inner,
        seed=args.seed,
        threads=args.threads,
        emd="static" not in abl,
        prior=prior,  # type: ignore[arg-type]
        dag="no_dag" not in abl,
    )


def run(args: argparse.Namespace) -> int:
    console = Console()
    data = Path(args.data)
    if data.is_file() and data.suffix.lower() == ".csv":
        return _prior_only(data, args, console)
    if not args.out:
        raise InputError("crwm distill needs --out PATH for the artifact JSON, e.g. --out crwm.json.")
    dataset = read_dataset(data)
    config = config_from(args)
    out = Path(args.out)
    ckpt = out.with_name(out.name + ".ckpt")
    if args.fresh and ckpt.exists():
        ckpt.unlink()
    truth = data / TRUTH_FILE
    synthetic = args.synthetic or truth.is_file()
    command = _command(args)
    if truth.is_file():
        made_by = json.loads(truth.read_text()).get("command")
        command = f"{made_by} && {command}" if made_by else command
    tasks = sorted(set(dataset.steps.column("task").to_pylist()))
    provenance = Provenance(
        kind="synthetic" if synthetic else "collected",
        tasks=tasks,
        dataset_sha256=dataset.sha256,
        command=command,
    )
    with Progress(
        TextColumn("distill"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} steps"),
        TimeRemainingColumn(),
        console=console,
        disable=args.quiet,
    ) as progress:
        bar = progress.add_task("distill", total=config.steps)
        result = distill_tables(
            dataset.steps,
            dataset.macro,
            config,
            provider=args.prior,
            prior_scale=args.prior_scale,
            edge_score=args.edge_score,
            provenance=provenance,
            checkpoint=ckpt,
            on_step=lambda done, total: progress.update(bar, completed=done),
            descriptions={t.id: t.description for t in list_tasks() if t.id in tasks},
        )
    result.artifact.save(out)
    ckpt.unlink(missing_ok=True)
    graph = CausalGraph(result.artifact)
    cls = graph.classify()
    if result.fit.resumed_from:
        console.print(f"resumed from step {result.fit.resumed_from}")
    console.print(
        f"wrote {out}: {len(result.artifact.variables)} variables, {int(graph.active.sum())} edges above "
        f"tau={graph.tau:.4g}, final h={result.fit.h:.2e}, mse={result.fit.mse:.4f}"
        + (" [synthetic]" if synthetic else "")
    )
    console.print(f"valid: {', '.join(cls.valid) or '-'}")
    console.print(f"spurious: {', '.join(cls.spurious) or '-'}")
    return 0


def _prior_only(path: Path, args: argparse.Namespace, console: Console) -> int:
    from crwm.dataset import macro_components
    from crwm.importers.bidexhands import import_bidexhands

    report = import_bidexhands(path)
    for line in report.lines():
        console.print(line, highlight=False)
    names = macro_components(report.table)
    provider = "fitness" if args.prior == DEFAULT_PROVIDER else args.prior
    raw = get_provider(provider).estimate(report.table, [*names, "score"], PriorContext(seed=args.seed))
    table = Table(title=f"strongest edges into score ({raw.provider} prior, standardized effects)")
    table.add_column("component")
    table.add_column("effect on score", justify="right")
    table.add_column("bootstrap sign support", justify="right")
    support = raw.support if raw.support is not None else None
    for name, effect in raw.edges_into_score(10):
        s = "" if support is None else f"{support[-1, raw.variables.index(name)]:.2f}"
        table.add_row(name, f"{effect:+.4f}", s)
    console.print(table)
    return 0
