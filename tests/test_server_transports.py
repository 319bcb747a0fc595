"""`crwm-serve` as a process: stdio with the legacy handshake IDEs speak, streamable HTTP with and without a token."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import anyio
import httpx2
import pytest
from mcp import Client, StdioServerParameters
from mcp.client.streamable_http import streamable_http_client
from mcp.shared._httpx_utils import create_mcp_http_client

from tests.server_artifact import VALID, make_artifact

ROOT = Path(__file__).resolve().parents[1]
ENV = {"PYTHONPATH": str(ROOT)}


@pytest.fixture(scope="module")
def push_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_artifact(tmp_path_factory.mktemp("crwm") / "crwm.json")


def stdio_params(*args: str) -> StdioServerParameters:
    return StdioServerParameters(command=sys.executable, args=["-m", "crwm.server", *args], env=ENV)


def test_stdio_legacy_handshake_lists_and_calls_tools(push_model: Path) -> None:
    async def main() -> Any:
        async with Client(stdio_params("--model", str(push_model)), mode="legacy") as c:
            info = c.server_info
            tools = {t.name for t in (await c.list_tools()).tools}
            q = await c.call_tool("query_causal_graph", {"task": "FetchPush-v4"})
            bad = await c.call_tool("list_components", {"category": "nope"})
            res = await c.read_resource("crwm://graph.mermaid")
            after = await c.call_tool("list_components", {"category": "grasp"})
            return info, tools, q, bad, res, after

    info, tools, q, bad, res, after = anyio.run(main)
    assert info is not None and info.name == "crwm"
    assert {"list_components", "query_causal_graph", "synthesize_reward"} <= tools
    assert set(q.structured_content["valid"]) == set(VALID)
    assert bad.is_error and "choose one of" in bad.content[0].text
    assert res.contents[0].text.startswith("flowchart LR")
    assert not after.is_error


def test_stdio_fifty_concurrent_calls_get_their_own_answers(push_model: Path) -> None:
    tasks = ["FetchReach-v4", "FetchPush-v4", "FetchPickAndPlace-v4", "FetchSlide-v4", "Reacher-v5", "Pusher-v5"]

    async def main() -> list[tuple[str, Any]]:
        out: list[tuple[str, Any]] = []
        async with Client(stdio_params("--model", str(push_model)), mode="legacy") as c:

            async def one(i: int) -> None:
                task = tasks[i % len(tasks)]
                out.append((task, await c.call_tool("list_components", {"task": task})))

            async with anyio.create_task_group() as tg:
                for i in range(50):
                    tg.start_soon(one, i)
        return out

    from crwm.task import get_task

    results = anyio.run(main)
    assert len(results) == 50
    for task, r in results:
        assert {c["name"] for c in r.structured_content["components"]} == set(get_task(task).components)


def test_stdout_carries_only_the_protocol(push_model: Path) -> None:
    init = {
        "jsonrpc": "2.0",
        "id": 1,
        "method": "initialize",
        "params": {"protocolVersion": "2025-06-18", "capabilities": {}, "clientInfo": {"name": "t", "version": "0"}},
    }
    proc = subprocess.run(
        [sys.executable, "-m", "crwm.server", "--model", str(push_model), "--log-level", "DEBUG"],
        input=json.dumps(init) + "\n",
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, **ENV},
    )
    lines = [json.loads(line) for line in proc.stdout.splitlines() if line.strip()]
    assert [m["id"] for m in lines] == [1] and lines[0]["result"]["serverInfo"]["name"] == "crwm"


def test_cli_refuses_bad_arguments_with_a_fix(push_model: Path, tmp_path: Path) -> None:
    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "crwm.server", *args],
            capture_output=True,
            text=True,
            timeout=60,
            env={**os.environ, **ENV},
            stdin=subprocess.DEVNULL,
        )

    missing = run("--model", str(tmp_path / "nope.json"))
    assert missing.returncode == 2 and "does not exist" in missing.stderr and missing.stdout == ""
    no_dir = run("--model", str(push_model), "--allow-dir", str(tmp_path / "absent"))
    assert no_dir.returncode == 2 and "is not a folder" in no_dir.stderr
    token_on_stdio = run("--model", str(push_model), "--token", "t")
    assert token_on_stdio.returncode == 2 and "streamable-http only" in token_on_stdio.stderr


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def http_server(push_model: Path) -> Iterator[tuple[str, str]]:
    """One server with a token and one without, on free localhost ports."""
    token = "s3cret-token"
    procs, urls = [], []
    for extra in (["--token", token], ["--allow-host", "crwm.test"]):
        port = free_port()
        procs.append(
            subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "crwm.server",
                    "--model",
                    str(push_model),
                    "--transport",
                    "streamable-http",
                    "--port",
                    str(port),
                    "--max-request-bytes",
                    "200000",
                    *extra,
                ],
                env={**os.environ, **ENV},
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
            )
        )
        urls.append(f"http://127.0.0.1:{port}/mcp")
    try:
        for url in urls:
            deadline = time.time() + 60
            while True:
                try:
                    httpx2.get(url.rsplit("/", 1)[0] + "/", timeout=1.0)
                    break
                except httpx2.TransportError:
                    if time.time() > deadline:
                        raise
                    time.sleep(0.1)
        yield urls[0], urls[1]
    finally:
        for p in procs:
            p.terminate()
            p.wait(timeout=10)
        for p in procs:
            assert p.stdout is not None and p.stdout.read() == b""  # logs go to stderr only


def call_over_http(url: str, headers: dict[str, str] | None = None) -> Any:
    async def main() -> Any:
        transport = streamable_http_client(url, http_client=create_mcp_http_client(headers=headers))
        async with Client(transport, mode="legacy") as c:
            return await c.call_tool("query_causal_graph", {"task": "FetchPush-v4"})

    return anyio.run(main)


def test_http_with_token_accepts_the_bearer_and_refuses_others(http_server: tuple[str, str]) -> None:
    url, _ = http_server
    r = call_over_http(url, {"Authorization": "Bearer s3cret-token"})
    assert set(r.structured_content["valid"]) == set(VALID)
    body = {"jsonrpc": "2.0", "id": 1, "method": "tools/list"}
    headers = {"Content-Type": "application/json", "Accept": "application/json, text/event-stream"}
    assert httpx2.post(url, json=body, headers=headers).status_code == 401
    wrong = httpx2.post(url, json=body, headers={**headers, "Authorization": "Bearer wrong"})
    assert wrong.status_code == 401 and "bearer token" in wrong.text


def test_http_without_token_serves_localhost_and_blocks_rebinding(http_server: tuple[str, str]) -> None:
    _, url = http_server
    r = call_over_http(url)
    assert set(r.structured_content["valid"]) == set(VALID)
    init = {
        "jsonrpc": "2.0",
        "id": 1,
        "method": "initialize",
        "params": {"protocolVersion": "2025-06-18", "capabilities": {}, "clientInfo": {"name": "t", "version": "0"}},
    }
    headers = {"Content-Type": "application/json", "Accept": "application/json, text/event-stream"}
    evil_origin = httpx2.post(url, json=init, headers={**headers, "Origin": "http://evil.example"})
    assert evil_origin.status_code == 403
    evil_host = httpx2.post(url, json=init, headers={**headers, "Host": "evil.example"})
    assert evil_host.status_code == 421
    port = url.split(":")[2].split("/")[0]
    named = httpx2.post(url, json=init, headers={**headers, "Host": f"crwm.test:{port}"})
    assert named.status_code == 200, named.text
    big = httpx2.post(url, content=b'{"x": "' + b"a" * 300_000 + b'"}', headers=headers)
    assert big.status_code == 413
    # The server is still alive after the refusals.
    assert call_over_http(url).structured_content["tau"] > 0


def test_garbage_on_stdin_does_not_stop_the_server(push_model: Path) -> None:
    init = {
        "jsonrpc": "2.0",
        "id": 1,
        "method": "initialize",
        "params": {"protocolVersion": "2025-06-18", "capabilities": {}, "clientInfo": {"name": "t", "version": "0"}},
    }
    call = {"jsonrpc": "2.0", "method": "tools/call", "params": {"name": "list_components"}}
    lines = [
        json.dumps(init),
        json.dumps({"jsonrpc": "2.0", "method": "notifications/initialized"}),
        "this is not json",
        '{"jsonrpc": "2.0", "id": 9, "method": 5}',
        "\x00" * 64,
        json.dumps({**call, "id": 2, "params": {**call["params"], "arguments": {"category": [1, 2]}}}),
        json.dumps({**call, "id": 3, "params": {**call["params"], "arguments": {"category": "grasp"}}}),
    ]
    proc = subprocess.Popen(
        [sys.executable, "-m", "crwm.server", "--model", str(push_model)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env={**os.environ, **ENV},
    )
    assert proc.stdin is not None and proc.stdout is not None
    proc.stdin.write("\n".join(lines) + "\n")
    proc.stdin.flush()
    answers: dict[int, Any] = {}
    while 3 not in answers:
        msg = json.loads(proc.stdout.readline())
        answers[msg["id"]] = msg
    proc.stdin.close()
    proc.wait(timeout=30)
    assert answers[2]["result"]["isError"] is True and "category" in answers[2]["result"]["content"][0]["text"]
    assert answers[3]["result"]["isError"] is False
    assert {c["category"] for c in answers[3]["result"]["structuredContent"]["components"]} == {"grasp"}
