"""`crwm components list|normalize|report`: the pool and name normalization."""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

from rich.console import Console
from rich.table import Table

from crwm.errors import InputError
from crwm.normalize import normalize_names
from crwm.pool import CATEGORIES, load_pool
from crwm.tools import list_components


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("components", help="list pool components and normalize task-specific names")
    s = p.add_subparsers(dest="action", required=True)
    lp = s.add_parser("list", help="list the pool's components")
    lp.add_argument("--category", choices=CATEGORIES)
    lp.add_argument("--task", help="only components a registered task computes")
    lp.add_argument("--query", help="words that must appear in name, aliases or description")
    lp.add_argument("--json", action="store_true", help="print JSON instead of a table")
    lp.set_defaults(func=_list)
    np_ = s.add_parser("normalize", help="map task-specific names onto the pool")
    np_.add_argument("names", nargs="+")
    np_.add_argument("--pool", type=Path, help="a pool JSON file instead of the packaged one")
    np_.set_defaults(func=_normalize)
    rp = s.add_parser("report", help="normalization report for the w_<name> columns of a macro CSV")
    rp.add_argument("csv", type=Path, help="CSV with w_<component> columns and an env_id column")
    rp.add_argument("--held-out", help="env_id whose names were not looked at when writing aliases")
    rp.add_argument("--pool", type=Path)
    rp.add_argument("--json", action="store_true")
    rp.set_defaults(func=_report)


def _list(args: argparse.Namespace) -> int:
    result = list_components(category=args.category, task=args.task, query=args.query)
    if args.json:
        print(result.model_dump_json(indent=1))
        return 0
    table = Table(title=f"{len(result.components)} of {result.total_in_pool} pool components")
    for col in ("name", "category", "shape", "node value", "sense", "description"):
        table.add_column(col)
    for c in result.components:
        table.add_row(c.name, c.category, str(c.shape), c.node_value, c.sense, c.description)
    Console().print(table)
    return 0


def _normalize(args: argparse.Namespace) -> int:
    report = normalize_names(args.names, load_pool(args.pool))
    table = Table()
    for col in ("name", "component", "method", "confidence", "note"):
        table.add_column(col)
    for m in report.mappings:
        table.add_row(m.name, m.component or "-", m.method, f"{m.confidence:.2f}", m.note)
    Console().print(table)
    return 0


def macro_csv_names(path: Path) -> dict[str, list[str]]:
    """Component names (w_<name> columns) active per env_id in an authors'-format macro CSV."""
    if not path.is_file():
        raise InputError(f"CSV {str(path)!r} does not exist; pass the macro CSV.")
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        fields = reader.fieldnames or []
        names = [c[2:] for c in fields if c.startswith("w_")]
        if not names or "env_id" not in fields:
            raise InputError(f"{str(path)!r} has no w_<component> columns or no env_id column.")
        active: dict[str, set[str]] = {}
        for row in reader:
            env = active.setdefault(row["env_id"], set())
            for n in names:
                flag = row.get(f"active_{n}", "")
                if flag not in ("", "0", "0.0", "False", "false"):
                    env.add(n)
    return {env: sorted(v) for env, v in sorted(active.items())} | {"*": names}


def _report(args: argparse.Namespace) -> int:
    pool = load_pool(args.pool)
    by_env = macro_csv_names(args.csv)
    everything = normalize_names(by_env["*"], pool)
    out: dict[str, object] = {"all": {"n": len(everything.mappings), **everything.counts}}
    if args.held_out:
        if args.held_out not in by_env:
            raise InputError(
                f"--held-out {args.held_out!r} is not an env_id of the CSV; choose one of {sorted(by_env)}."
            )
        held = normalize_names(by_env[args.held_out], pool)
        rule_only = sum(m.method in ("exact", "rule") for m in held.mappings) / max(1, len(held.mappings))
        out["held_out"] = {
            "env_id": args.held_out,
            "n": len(held.mappings),
            **held.counts,
            "coverage_rules_only": round(rule_only, 3),
            "coverage_with_aliases": round(held.coverage, 3),
        }
    out["unmapped"] = everything.proposed_extensions
    if args.json:
        print(json.dumps(out, indent=1))
        return 0
    console = Console()
    console.print(f"[bold]{args.csv}[/]: {len(everything.mappings)} component names")
    for m in everything.mappings:
        console.print(f"  {m.name:36s} {m.method:8s} {m.component or '-':34s} {m.confidence:.2f}", highlight=False)
    console.print(json.dumps(out, indent=1), highlight=False)
    return 0
