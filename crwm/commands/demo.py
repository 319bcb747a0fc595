"""`crwm demo`: the agent's reward-design flow against a real `crwm-serve` subprocess, written up as a report.

The demo is an MCP client like an IDE: it spawns the server over stdio (legacy handshake), then lists the
components, queries the graph for a task, renders the causal prompt, synthesizes a reward from the graph,
validates it and measures its offline AUC on the packaged real trajectories; as the contrast it adds one
spurious term to that reward, as a hand-written reward would, and shows what validation and AUC say of it.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from rich.console import Console

from crwm.errors import CRWMError, InputError
from crwm.export import draw_png
from crwm.task import get_task
from crwm.tools.model import load_graph
from crwm.tools.synthesize import RECIPES, find_roles

DEFAULT_TASK = "FetchPush-v4"
# The weight a hand-written reward gives its plausible-looking extra term.
SPURIOUS_WEIGHT = 0.5


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="walk the reward-design flow through the MCP server and write a report")
    p.add_argument("--task", default=DEFAULT_TASK, help=f"registered task (default {DEFAULT_TASK})")
    p.add_argument("--model", type=Path, help="CRWM artifact JSON (default: the packaged one)")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="report folder (default out/demo)")
    p.set_defaults(func=run)


class DemoError(CRWMError):
    """A step of the demo could not be done; the message says which and why."""


def server_parameters(model: Path | None) -> Any:
    """How to spawn crwm-serve: this interpreter, so that the server runs the same crwm as the demo."""
    from mcp import StdioServerParameters

    args = ["-m", "crwm.server"]
    if model is not None:
        args += ["--model", str(model.resolve())]
    # The SDK passes only a few safe variables to the child; PYTHONPATH decides which crwm it imports.
    env = {"PYTHONPATH": os.environ["PYTHONPATH"]} if os.environ.get("PYTHONPATH") else None
    return StdioServerParameters(command=sys.executable, args=args, env=env)


def with_spurious_term(code: str, component: str, expression: str) -> str:
    """`code` with one more term, `+ SPURIOUS_WEIGHT * <component>`, in the total and the components."""
    lines = code.splitlines()
    at = next(i for i, line in enumerate(lines) if line.strip().startswith("total = "))
    lines[at] += f" + {SPURIOUS_WEIGHT} * {component}"
    lines.insert(at, f"    {component} = {expression}  # looks related to the task")
    end = next(i for i, line in enumerate(lines) if line.strip() == "}" and i > at)
    lines.insert(end, f'        "{component}": {component},')
    return "\n".join(lines) + "\n"


async def walk(task: str, model: Path | None, out: Path, console: Console) -> dict[str, Any]:
    """Run the flow through a stdio MCP client and return what each step answered."""
    from mcp import Client

    steps: dict[str, Any] = {"task": task}

    def say(step: str, text: str) -> None:
        console.print(f"[bold cyan]{step}[/] {text}", highlight=False)

    t0 = time.perf_counter()
    async with Client(server_parameters(model), mode="legacy") as c:
        steps["connect_s"] = time.perf_counter() - t0
        offered = {t.name for t in (await c.list_tools()).tools}
        say("connected", f"to crwm-serve over stdio in {steps['connect_s']:.2f} s; tools: {', '.join(sorted(offered))}")

        async def call(name: str, arguments: dict[str, Any]) -> dict[str, Any]:
            if name not in offered:
                raise DemoError(f"the server does not offer {name}; install the full crwm package (pip install crwm).")
            r = await c.call_tool(name, arguments)
            if r.is_error:
                raise DemoError(f"{name} failed: {r.content[0].text}")
            return dict(r.structured_content or {})

        comps = await call("list_components", {"task": task})
        steps["components"] = [x["name"] for x in comps["components"]]
        say("1 list_components", f"{task} can compute {len(steps['components'])}: {', '.join(steps['components'])}")

        q = await call("query_causal_graph", {"task": task})
        steps["query"] = q
        say(
            "2 query_causal_graph",
            f"tau = {q['tau']:.3g}; valid: {', '.join(q['valid']) or '-'}; "
            f"spurious: {', '.join(q['spurious']) or '-'}; not covered: {', '.join(q['not_covered']) or '-'}",
        )
        for w in q["warnings"]:
            console.print(f"  [yellow]warning:[/] {w}", highlight=False)

        prompt = await c.get_prompt("causal_reward_design", {"task": task})
        steps["prompt"] = "\n\n".join(m.content.text for m in prompt.messages)  # type: ignore[union-attr]
        (out / "prompt.md").write_text(steps["prompt"])
        say("3 causal_reward_design", f"prompt rendered ({len(steps['prompt'])} characters) -> {out / 'prompt.md'}")

        s = await call("synthesize_reward", {"task": task})
        steps["synthesized"] = s
        (out / "reward_crwm.py").write_text(s["code"])
        terms = ", ".join(f"{t['coefficient']:+.3g}·{t['component']}" for t in s["terms"])
        say("4 synthesize_reward", f"{terms} -> {out / 'reward_crwm.py'}")

        steps["validation"] = await call("validate_reward_code", {"code": s["code"], "task": task})
        say("5 validate_reward_code", _validation_line(steps["validation"]))

        trajectories = f"{task}.parquet"
        steps["auc"] = await call("evaluate_offline_auc", {"code": s["code"], "trajectories": trajectories})
        say("6 evaluate_offline_auc", _auc_line(steps["auc"]))

        contrast = _contrast_term(task, q["spurious"])
        if contrast is None:
            steps["contrast"] = None
            say("7 contrast", "no spurious component of this task can be computed from its observations; skipped")
        else:
            name, expression = contrast
            code = with_spurious_term(s["code"], name, expression)
            (out / "reward_with_spurious.py").write_text(code)
            validation = await call("validate_reward_code", {"code": code, "task": task})
            auc = await call("evaluate_offline_auc", {"code": code, "trajectories": trajectories})
            steps["contrast"] = {"component": name, "code": code, "validation": validation, "auc": auc}
            say(
                "7 contrast",
                f"the same reward + {SPURIOUS_WEIGHT}·{name} (spurious): "
                f"{_validation_line(validation)}; {_auc_line(auc)}",
            )
    return steps


def _contrast_term(task: str, spurious: list[str]) -> tuple[str, str] | None:
    """The first spurious component of the task that its observations can compute, and its expression."""
    from crwm.pool import load_pool

    space = get_task(task).observation_space
    roles = find_roles(space, load_pool())
    for name in spurious:
        if name in RECIPES and all(r in roles for r in RECIPES[name][0]):
            return name, RECIPES[name][1].format(**roles)
    return None


def _validation_line(report: dict[str, Any]) -> str:
    """Contract verdict, then the spurious components by verdict: present (kept), pruned (proven zero), unknown."""
    if not report.get("ok"):
        errors = "; ".join(e.get("message", "") for e in report.get("errors", [])) or "see the report"
        return f"contract NOT ok: {errors}"
    by: dict[str, list[str]] = {"present": [], "pruned": [], "unknown": []}
    for v in report.get("verdicts", []):
        by.setdefault(v["verdict"], []).append(v["component"])
    parts = [f"{k}: {', '.join(names)}" for k, names in by.items() if names]
    return "contract ok; " + ("; ".join(parts) if parts else "no spurious components to check")


def _auc_line(report: dict[str, Any]) -> str:
    return (
        f"AUC {report['auc']:.3f} [{report['ci_low']:.3f}, {report['ci_high']:.3f}] on "
        f"{report['n_success']} successful vs {report['n_failure']} failed trajectories"
    )


def write_report(steps: dict[str, Any], out: Path, graph_png: Path) -> Path:
    """A Markdown report of the flow with the graph drawing's path."""
    q, s = steps["query"], steps["synthesized"]
    lines = [
        f"# crwm demo: reward design for {steps['task']}",
        "",
        f"Written {_dt.datetime.now(_dt.UTC).isoformat(timespec='seconds')} by `crwm demo` through a stdio MCP client "
        f"(server connected in {steps['connect_s']:.2f} s).",
        "",
    ]
    lines += [f"> **Warning.** {w}" for w in q["warnings"]] + [""]
    lines += [
        "## The CRWM's view of the task",
        "",
        f"- threshold tau = {q['tau']:.4g}, provenance `{q['provenance']}`",
        f"- valid (a path to `{q['score']}`): {', '.join(q['valid']) or '-'}",
        f"- spurious (no path): {', '.join(q['spurious']) or '-'}",
        f"- not covered by the graph: {', '.join(q['not_covered']) or '-'}",
        f"- graph drawing: `{graph_png}`",
        "",
        "| source | target | weight | sign |",
        "|---|---|---|---|",
    ]
    lines += [f"| {a} | {b} | {w:.3f} | {sign:+d} |" for a, b, w, sign in q["triplets"]]
    lines += ["", "## Reward synthesized from the graph (no LLM)", "", "```python", s["code"].rstrip(), "```", ""]
    lines += [f"- not computable from the observations: {n['component']} ({n['reason']})" for n in s["not_computable"]]
    lines += [
        "",
        "## Validation and offline alignment",
        "",
        "| reward | validation | offline AUC [CI] |",
        "|---|---|---|",
    ]
    lines.append(f"| from the CRWM | {_validation_line(steps['validation'])} | {_auc_cell(steps['auc'])} |")
    isolation = steps["validation"].get("isolation") or "unknown"
    contrast = steps.get("contrast")
    if contrast:
        lines.append(
            f"| + {SPURIOUS_WEIGHT}·{contrast['component']} (spurious) | {_validation_line(contrast['validation'])} | "
            f"{_auc_cell(contrast['auc'])} |"
        )
    auc = steps["auc"]
    if contrast and contrast["auc"]["auc"] > auc["auc"]:
        lines += [
            "",
            f"The spurious term raises the offline AUC on these recordings, yet the CRWM finds no causal path from "
            f"{contrast['component']} to {q['score']}: it is correlated with success in how the recordings were made, "
            "and a policy trained on it can raise it without succeeding. Offline AUC measures agreement with recorded "
            "trajectories only; the validation verdict is what keeps the term out.",
        ]
    sources = ", ".join(Path(p).name for p in auc["sources"])
    lines += [
        "",
        f"AUC: the probability that a successful recorded trajectory of {steps['task']} gets a higher mean reward than "
        f"a failed one (0.5 = chance), over {auc['n_pairs']} pairs from {sources}.",
        "",
        f"Reward code ran in the sandbox (isolation: {isolation}).",
        "",
        "Per-term AUCs of the synthesized reward (of the raw term, and of the term as it enters the total, i.e. "
        "with its coefficient's sign: a cost term separates well when its raw AUC is low):",
        "",
    ]
    coef = {t["component"]: t["coefficient"] for t in s["terms"]}
    for c in auc.get("components", []):
        signed = c["auc"] if c["auc"] is None or coef.get(c["name"], 1.0) >= 0 else 1.0 - c["auc"]
        lines.append(f"- {c['name']}: raw {_fmt(c['auc'])}, as weighted {_fmt(signed)}")
    lines += ["", "The rendered causal reward-design prompt is in `prompt.md`.", ""]
    path = out / "demo_report.md"
    path.write_text("\n".join(lines))
    (out / "demo_steps.json").write_text(json.dumps(steps, indent=1, default=str))
    return path


def _fmt(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.3f}"


def _auc_cell(r: dict[str, Any]) -> str:
    return f"{r['auc']:.3f} [{r['ci_low']:.3f}, {r['ci_high']:.3f}]"


def run(args: argparse.Namespace) -> int:
    import anyio

    console = Console()
    get_task(args.task)
    if args.model is not None and not args.model.is_file():
        raise InputError(f"--model {str(args.model)!r} does not exist; pass a CRWM artifact JSON or leave it out.")
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    graph = load_graph(args.model)
    try:
        steps = anyio.run(walk, args.task, args.model, out, console)
    except BaseExceptionGroup as group:
        # The client's task groups wrap a failed step; show its sentence, not the group's traceback.
        own = group.subgroup(CRWMError)
        while own is not None and isinstance(own.exceptions[0], BaseExceptionGroup):
            own = own.exceptions[0]
        if own is None:
            raise
        raise own.exceptions[0] from None
    nodes = steps["query"]["subgraph_nodes"] or None
    png = draw_png(graph, out / "graph.png", nodes, title=f"CRWM subgraph for {args.task} (tau = {graph.tau:.3g})")
    report = write_report(steps, out, png)
    console.print(f"\nreport: {report}\ngraph:  {png}", highlight=False)
    return 0
