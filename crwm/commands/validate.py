"""`crwm validate reward.py`: check reward code and prove spurious components are pruned."""

from __future__ import annotations

import argparse
from pathlib import Path

from rich.console import Console

from crwm.errors import InputError
from crwm.tools.validate import ValidationReport, validate_reward_code


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser(
        "validate",
        help="validate reward code in the sandbox and check that spurious components are pruned",
        description="Compile reward code restricted, run the reward-contract checks in the sandbox, "
        "and give a "
        "pruned / present / unknown verdict for every spurious component.",
    )
    p.add_argument("reward", type=Path, help="Python file (or saved LLM reply) defining compute_reward")
    p.add_argument("--task", help="registered task id: gives the observation space and the components to classify")
    p.add_argument(
        "--graph",
        type=Path,
        help="CRWM artifact JSON whose spurious components are checked (default with --task and no "
        "--spurious: the packaged default artifact)",
    )
    p.add_argument(
        "--spurious",
        nargs="+",
        default=None,
        metavar="NAME",
        help="spurious component names to check (instead of, or besides, the graph's)",
    )
    p.add_argument("--timeout", type=float, default=10.0, help="seconds the sandboxed checks may take (10)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=run)


def spurious_from_graph(graph: Path | None, task: str | None) -> tuple[list[str], str]:
    """The spurious components of a CRWM artifact (only the task's components when a task is given).

    `graph=None` uses the packaged default artifact. Also returns a note to show when it is synthetic.
    """
    from crwm.artifact import load_artifact
    from crwm.graph import CausalGraph
    from crwm.task import get_task

    artifact = load_artifact(graph)
    components = get_task(task).components if task else None
    spurious = CausalGraph(artifact).classify(components).spurious
    where = "the packaged default CRWM" if graph is None else str(graph)
    note = f"spurious components from {where}: {', '.join(spurious) or 'none'}"
    if artifact.is_synthetic:
        note += " (a synthetic graph, not learned from collected data)"
    return spurious, note


def run(args: argparse.Namespace) -> int:
    path: Path = args.reward
    if not path.is_file():
        raise InputError(f"reward file {str(path)!r} does not exist; pass a .py file that defines compute_reward.")
    spurious = list(args.spurious or [])
    note = ""
    if args.graph is not None or (args.task and args.spurious is None):
        from_graph, note = spurious_from_graph(args.graph, args.task)
        spurious += [s for s in from_graph if s not in spurious]
    report = validate_reward_code(path.read_text(), spurious=spurious, task=args.task, timeout_s=args.timeout)
    if args.json:
        print(report.model_dump_json(indent=2))
    else:
        console = Console()
        if note:
            console.print(note, highlight=False)
        show(report, console)
    return 0 if report.ok and not any(v.verdict == "present" for v in report.verdicts) else 1


def show(report: ValidationReport, console: Console) -> None:
    status = "[green]ok[/]" if report.ok else "[red]failed[/]"
    console.print(f"reward code: {status}  (isolation: {report.isolation or 'not run'})", highlight=False)
    for e in report.errors:
        where = f"line {e.line}: " if e.line else ""
        console.print(
            f"  [red]{e.kind}[/] {where}{e.message}" + (f"\n    fix: {e.fix}" if e.fix else ""),
            highlight=False,
        )
    for w in report.warnings:
        console.print(f"  [yellow]warning[/] {w}", highlight=False)
    if report.inputs_used:
        console.print(f"  inputs used: {', '.join(report.inputs_used)}", highlight=False)
    colour = {"pruned": "green", "present": "red", "unknown": "yellow"}
    for v in report.verdicts:
        carriers = ", ".join(v.inputs or [f"term {t}" for t in v.terms]) or "nothing"
        lines = f", lines {', '.join(map(str, v.lines))}" if v.lines else ""
        console.print(
            f"  [{colour[v.verdict]}]{v.verdict:7s}[/] {v.component} "
            f"(via {carriers}; static {v.static}, dynamic {v.dynamic}{lines})\n          {v.why}",
            highlight=False,
        )
    total = report.timings_ms.get("total")
    if total is not None:
        console.print(f"  took {total:.0f} ms", highlight=False)
