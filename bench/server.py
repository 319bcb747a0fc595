"""Latency of crwm-serve: p50/p99 per tool in-process and over stdio beside an echo tool, and spawn-to-first-response.

Each tool is timed beside an `echo` tool added to the same server and called over the same transport in
the same run, so the ratio shows what the tool itself costs on top of the SDK and the transport. Three
paths: in-process through `mcp.Client` (SDK dispatch plus the Python client's output-schema validation),
stdio through `mcp.Client` (what a Python agent sees), and stdio as raw JSON-RPC lines (what any IDE sees of
the server: no client-side validation). Spawn-to-first-response is timed for `crwm-serve` beside a bare
`MCPServer` with only the echo tool (the SDK's own start-up floor).

    python bench/server.py [--model CRWM.json] [--n 200] [--json out/bench_server.json]

Goals (issue): list_components / query_causal_graph p99 <= 5 ms over stdio; validate_reward_code p50 <= 100 ms;
first response <= 1.5 s after spawn.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from pydantic import BaseModel

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TASK = "FetchPush-v4"
SLOW_TOOLS = {"validate_reward_code": 30, "evaluate_offline_auc": 5}


class Echo(BaseModel):
    text: str


def echo(text: str) -> Echo:
    """Return the text unchanged (the transport's floor)."""
    return Echo(text=text)


def bench_artifact(path: Path) -> Path:
    """A CRWM over the FetchPush components with a chain to score and spurious side branches."""
    import numpy as np

    from crwm.artifact import CRWMArtifact, Provenance

    names = [
        "action_magnitude",
        "hand_velocity",
        "hand_object_distance",
        "object_goal_distance",
        "object_velocity",
        "object_angular_velocity",
        "object_height",
        "gripper_opening",
        "score",
    ]
    ix = {v: i for i, v in enumerate(names)}
    M = np.random.default_rng(0).uniform(-0.03, 0.03, (len(names), len(names)))
    M[:, ix["score"]] = 0.0
    np.fill_diagonal(M, 0.0)
    for src, dst, w in [
        ("action_magnitude", "hand_velocity", 0.5),
        ("hand_velocity", "hand_object_distance", -0.4),
        ("hand_object_distance", "object_goal_distance", 0.6),
        ("object_goal_distance", "score", -0.8),
        ("hand_velocity", "object_velocity", 0.7),
    ]:
        M[ix[dst], ix[src]] = w
    return CRWMArtifact.from_matrices(M, names, Provenance(kind="synthetic", command="bench/server.py")).save(path)


def calls(code: str) -> list[tuple[str, dict[str, Any]]]:
    from crwm.task import get_task

    space = get_task(TASK).observation_space
    return [
        ("echo", {"text": "ping"}),
        ("list_components", {}),
        ("list_components", {"task": TASK}),
        ("query_causal_graph", {"task": TASK}),
        ("synthesize_reward", {"task": TASK}),
        ("validate_reward_code", {"code": code, "observation_space": space}),
        ("evaluate_offline_auc", {"code": code, "trajectories": f"{TASK}.parquet"}),
    ]


def label(name: str, args: dict[str, Any]) -> str:
    return f"{name}(task)" if name == "list_components" and args else name


def summary(ms: list[float]) -> dict[str, float]:
    import numpy as np

    a = np.asarray(ms)
    return {"n": len(ms), "p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99))}


async def time_calls(
    call: Callable[[str, dict[str, Any]], Awaitable[Any]],
    plan: list[tuple[str, dict[str, Any]]],
    tools: set[str],
    n: int,
) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for name, args in plan:
        if name not in tools:
            continue
        reps = SLOW_TOOLS.get(name, n)
        await call(name, args)  # warm: caches, sandbox worker, first import
        ms = []
        for _ in range(reps):
            t = time.perf_counter()
            await call(name, args)
            ms.append((time.perf_counter() - t) * 1e3)
        out[label(name, args)] = summary(ms)
    return out


def serve_command(model: Path, bare: bool = False) -> list[str]:
    return [sys.executable, str(Path(__file__).resolve()), "--serve-bare" if bare else "--serve", "--model", str(model)]


def env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}


class RawStdio:
    """A JSON-RPC line client on a spawned server's stdin/stdout: no SDK on the client side."""

    def __init__(self, argv: list[str]) -> None:
        self.t0 = time.perf_counter()
        self.proc = subprocess.Popen(
            argv,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            env=env(),
            text=True,
            bufsize=1,
        )
        self.next_id = 0

    def request(self, method: str, params: dict[str, Any]) -> dict[str, Any]:
        self.next_id += 1
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(
            json.dumps({"jsonrpc": "2.0", "id": self.next_id, "method": method, "params": params}) + "\n"
        )
        self.proc.stdin.flush()
        while True:
            msg = json.loads(self.proc.stdout.readline())
            if msg.get("id") == self.next_id:
                return msg

    def initialize(self) -> float:
        """Handshake; returns seconds from spawn to the initialize response."""
        self.request(
            "initialize",
            {"protocolVersion": "2025-06-18", "capabilities": {}, "clientInfo": {"name": "bench", "version": "0"}},
        )
        t = time.perf_counter() - self.t0
        assert self.proc.stdin is not None
        self.proc.stdin.write(json.dumps({"jsonrpc": "2.0", "method": "notifications/initialized"}) + "\n")
        self.proc.stdin.flush()
        return t

    def close(self) -> None:
        """End of input ends the server; one that takes longer than 30 s is stopped."""
        assert self.proc.stdin is not None
        self.proc.stdin.close()
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.terminate()
            self.proc.wait(timeout=10)


def spawn_times(argv: list[str], first_call: tuple[str, dict[str, Any]], reps: int = 5) -> dict[str, float]:
    init, first = [], []
    for _ in range(reps):
        c = RawStdio(argv)
        init.append(c.initialize())
        r = c.request("tools/call", {"name": first_call[0], "arguments": first_call[1]})
        assert "result" in r and not r["result"].get("isError"), r
        first.append(time.perf_counter() - c.t0)
        c.close()
    return {"initialize_s": statistics.median(init), "first_tool_call_s": statistics.median(first)}


def run_server(model: Path, bare: bool) -> None:
    """Serve over stdio with the echo tool added; `bare`: an MCPServer with nothing else (the SDK's floor)."""
    if bare:
        from mcp.server.mcpserver import MCPServer

        server = MCPServer("bare")
    else:
        from crwm.server.server import ServerConfig, create_server

        server = create_server(ServerConfig(model=model))
    server.add_tool(echo)
    server.run("stdio")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--model", type=Path, help="CRWM artifact (default: the packaged one, else a bench artifact)")
    p.add_argument("--n", type=int, default=200, help="calls per fast tool and path")
    p.add_argument("--json", type=Path, help="also write the numbers here")
    p.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--serve-bare", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.serve or args.serve_bare:
        run_server(args.model, bare=args.serve_bare)
        return 0

    import anyio
    from mcp import Client, StdioServerParameters

    from crwm.server.server import ServerConfig, create_server
    from crwm.tools.model import load_graph
    from crwm.tools.synthesize import synthesize_reward

    model = args.model
    if model is None:
        try:
            load_graph(None)
            from importlib import resources

            model = Path(str(resources.files("crwm") / "data" / "default_crwm.json"))
        except Exception:  # noqa: BLE001 - no packaged CRWM yet: the bench brings its own
            model = bench_artifact(Path(tempfile.mkdtemp()) / "bench_crwm.json")
    code = synthesize_reward(task=TASK, model=model).code
    plan = calls(code)
    results: dict[str, Any] = {"model": str(model), "python": sys.version.split()[0]}

    async def in_process() -> dict[str, Any]:
        server = create_server(ServerConfig(model=model))
        server.add_tool(echo)
        async with Client(server) as c:
            tools = {t.name for t in (await c.list_tools()).tools}
            return await time_calls(c.call_tool, plan, tools, args.n)

    async def stdio_client() -> dict[str, Any]:
        e = env()
        params = StdioServerParameters(
            command=sys.executable, args=serve_command(model)[1:], env={"PYTHONPATH": e["PYTHONPATH"]}
        )
        async with Client(params, mode="legacy") as c:
            tools = {t.name for t in (await c.list_tools()).tools}
            return await time_calls(c.call_tool, plan, tools, args.n)

    def stdio_raw() -> dict[str, Any]:
        c = RawStdio(serve_command(model))
        c.initialize()
        tools = {t["name"] for t in c.request("tools/list", {})["result"]["tools"]}

        async def call(name: str, a: dict[str, Any]) -> Any:
            r = c.request("tools/call", {"name": name, "arguments": a})
            if r["result"].get("isError"):
                raise RuntimeError(f"{name} failed: {r['result']['content'][0]['text']}")
            return r

        try:
            return anyio.run(time_calls, call, plan, tools, args.n)
        finally:
            c.close()

    print(f"crwm-serve latency ({args.n} calls per fast tool; model {model})", flush=True)
    results["in_process_client"] = anyio.run(in_process)
    results["stdio_client"] = anyio.run(stdio_client)
    results["stdio_raw_jsonrpc"] = stdio_raw()
    first = ("list_components", {"task": TASK})
    results["spawn"] = {
        "crwm-serve": spawn_times([sys.executable, "-m", "crwm.server", "--model", str(model)], first),
        "bare MCPServer + echo": spawn_times(serve_command(model, bare=True), ("echo", {"text": "ping"})),
    }

    header = f"{'tool':<24}" + "".join(f"{k:>34}" for k in ("in-process client", "stdio client", "stdio raw JSON-RPC"))
    print(header)
    print(f"{'':<24}" + "   p50 ms   p99 ms  x echo p50" * 3)
    paths = ("in_process_client", "stdio_client", "stdio_raw_jsonrpc")
    for tool in results["in_process_client"]:
        row = f"{tool:<24}"
        for path in paths:
            r, e = results[path].get(tool), results[path]["echo"]
            row += " " * 34 if r is None else f"{r['p50_ms']:9.2f}{r['p99_ms']:9.2f}{r['p50_ms'] / e['p50_ms']:12.1f}  "
        print(row)
    s = results["spawn"]
    print("\nspawn to first response (median of 5)   initialize   first tool call")
    for k, v in s.items():
        print(f"  {k:<38}{v['initialize_s']:9.3f} s{v['first_tool_call_s']:12.3f} s")
    ratio = s["crwm-serve"]["first_tool_call_s"] / s["bare MCPServer + echo"]["first_tool_call_s"]
    print(f"  crwm-serve / bare SDK server: {ratio:.2f}x")

    raw = results["stdio_raw_jsonrpc"]
    goals = [
        ("list_components p99 over stdio <= 5 ms (raw)", raw["list_components"]["p99_ms"] <= 5),
        ("query_causal_graph p99 over stdio <= 5 ms (raw)", raw["query_causal_graph"]["p99_ms"] <= 5),
        ("first response <= 1.5 s after spawn", s["crwm-serve"]["initialize_s"] <= 1.5),
    ]
    if "validate_reward_code" in raw:
        goals.append(("validate_reward_code p50 <= 100 ms (raw)", raw["validate_reward_code"]["p50_ms"] <= 100))
    print("\ngoals:")
    for text, ok in goals:
        print(f"  [{'met' if ok else 'NOT met'}] {text}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
