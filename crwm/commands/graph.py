"""`crwm graph show|export|query`: inspect a CRWM artifact through the tools layer."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rich.console import Console
from rich.table import Table

from crwm.export import FORMATS, export
from crwm.tools import query_causal_graph
from crwm.tools.model import load_graph


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("graph", help="show, export or query a CRWM artifact")
    s = p.add_subparsers(dest="action", required=True)
    for name, helptext in (
        ("show", "print tau, active edges and valid/spurious variables"),
        ("export", "write the graph as csv, graphml, dot, mermaid or png"),
        ("query", "query the graph for components or a registered task"),
    ):
        a = s.add_parser(name, help=helptext)
        a.add_argument("--model", type=Path, help="CRWM artifact JSON (default: the packaged one)")
        if name == "export":
            a.add_argument("--format", choices=FORMATS, required=True)
            a.add_argument("--out", type=Path, required=True)
            a.add_argument("--task", help="only the subgraph of a registered task")
        if name == "query":
            a.add_argument("--components", nargs="+")
            a.add_argument("--task")
            a.add_argument("--format", choices=("triplets", "mermaid", "json"), default="triplets")
            a.add_argument("--prompt", action="store_true", help="also print the rendered causal prompt")
        a.set_defaults(func={"show": _show, "export": _export, "query": _query}[name])


def _show(args: argparse.Namespace) -> int:
    r = query_causal_graph(model=args.model)
    console = Console()
    for w in r.warnings:
        console.print(f"[yellow]warning:[/] {w}")
    console.print(f"tau = {r.tau:.4g}; {len(r.triplets)} active edges; provenance: {r.provenance}")
    table = Table("source", "target", "weight", "sign")
    for s, t, w, sign in r.triplets:
        table.add_row(s, t, f"{w:.3f}", f"{sign:+d}")
    console.print(table)
    console.print(f"valid: {', '.join(r.valid) or '-'}")
    console.print(f"spurious: {', '.join(r.spurious) or '-'}")
    return 0


def _export(args: argparse.Namespace) -> int:
    graph = load_graph(args.model)
    nodes = None
    if args.task:
        nodes = query_causal_graph(task=args.task, model=args.model).subgraph_nodes
    path = export(graph, args.format, args.out, nodes)
    print(path)
    return 0


def _query(args: argparse.Namespace) -> int:
    r = query_causal_graph(components=args.components, task=args.task, format=args.format, model=args.model)
    data = r.model_dump(exclude={"prompt", "task_prompt"} if not args.prompt else set())
    print(json.dumps(data, indent=1))
    return 0
