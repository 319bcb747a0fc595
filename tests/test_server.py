"""The MCP server in-process through a real client: every tool, prompt and resource, errors, concurrency."""

from __future__ import annotations

import json
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import anyio
import pytest
from mcp import Client

from crwm.server.server import MAX_CODE_CHARS, ServerConfig, create_server
from crwm.tools.model import SYNTHETIC_WARNING
from tests.server_artifact import SPURIOUS, VALID, make_artifact


@pytest.fixture(scope="module")
def push_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_artifact(tmp_path_factory.mktemp("crwm") / "crwm.json")


def with_client(config: ServerConfig, body: Callable[[Client], Awaitable[Any]]) -> Any:
    async def main() -> Any:
        async with Client(create_server(config)) as client:
            return await body(client)

    return anyio.run(main)


def test_tools_are_listed_read_only_with_output_schemas(push_model: Path) -> None:
    async def body(c: Client) -> Any:
        return (await c.list_tools()).tools

    tools = {t.name: t for t in with_client(ServerConfig(model=push_model), body)}
    assert {"list_components", "query_causal_graph", "synthesize_reward"} <= set(tools)
    for t in tools.values():
        assert t.annotations is not None and t.annotations.read_only_hint is True
        assert t.annotations.destructive_hint is False
        assert t.output_schema is not None and t.output_schema["type"] == "object"
        assert t.description
    assert "format" in tools["query_causal_graph"].input_schema["properties"]


def test_list_components_filters_by_category_task_and_query(push_model: Path) -> None:
    async def body(c: Client) -> Any:
        every = await c.call_tool("list_components", {})
        contact = await c.call_tool("list_components", {"category": "contact"})
        push = await c.call_tool("list_components", {"task": "FetchPush-v4"})
        found = await c.call_tool("list_components", {"query": "object goal distance"})
        return every, contact, push, found

    every, contact, push, found = with_client(ServerConfig(model=push_model), body)
    assert not every.is_error and every.structured_content["total_in_pool"] == 50
    assert len(every.structured_content["components"]) == 50
    assert {c["category"] for c in contact.structured_content["components"]} == {"contact"}
    push_names = {c["name"] for c in push.structured_content["components"]}
    assert "object_goal_distance" in push_names and "object_placed" not in push_names
    assert [c["name"] for c in found.structured_content["components"]][0] == "object_goal_distance"


def test_query_causal_graph_for_a_task_gives_split_prompt_and_the_synthetic_warning(push_model: Path) -> None:
    async def body(c: Client) -> Any:
        return await c.call_tool("query_causal_graph", {"task": "FetchPush-v4", "format": "json"})

    r = with_client(ServerConfig(model=push_model), body)
    assert not r.is_error
    q = r.structured_content
    assert set(q["valid"]) == set(VALID)
    assert set(q["spurious"]) == set(SPURIOUS)
    assert q["not_covered"] == ["success"]
    assert 0.03 < q["tau"] < 0.4
    edges = {(e["source"], e["target"]): e["sign"] for e in q["edges"]}
    assert edges[("object_goal_distance", "score")] == -1
    assert ("hand_velocity", "object_velocity") in edges
    assert "Directive 1 - causal pruning" in q["prompt"] and "object_velocity" in q["prompt"]
    assert "def compute_reward(grip_pos" in q["task_prompt"]
    assert q["provenance"] == "synthetic" and SYNTHETIC_WARNING in q["warnings"]


def test_query_causal_graph_normalizes_names_and_formats_mermaid(push_model: Path) -> None:
    async def body(c: Client) -> Any:
        return await c.call_tool(
            "query_causal_graph",
            {
                "components": ["cube_goal_dist", "object_velocity", "door_openness"],
                "observation_space": {"cube_pos": [3], "goal_pos": 3},
                "format": "mermaid",
                "description": "Push a cube to a goal.",
            },
        )

    q = with_client(ServerConfig(model=push_model), body).structured_content
    mapped = {m["name"]: m["component"] for m in q["names"]}
    assert mapped["cube_goal_dist"] == "object_goal_distance"
    assert q["valid"] == ["object_goal_distance"] and q["spurious"] == ["object_velocity"]
    assert q["not_covered"] == ["articulation_openness"]
    assert q["mermaid"].startswith("flowchart LR") and "object_goal_distance -->|-" in q["mermaid"]
    assert q["triplets"] == [] and "Push a cube to a goal." in q["task_prompt"]


def test_synthesize_reward_through_the_server_drops_spurious_terms(push_model: Path) -> None:
    async def body(c: Client) -> Any:
        return await c.call_tool("synthesize_reward", {"task": "FetchPush-v4"})

    s = with_client(ServerConfig(model=push_model), body).structured_content
    assert {t["component"] for t in s["terms"]} == set(VALID)
    body = s["code"].split("def compute_reward")[1]
    assert "object_velp" not in s["observations_used"] and "object_velocity" not in body.split("):", 1)[1]
    assert SYNTHETIC_WARNING in s["warnings"]


def test_prompts_render_the_templates_for_a_task(push_model: Path) -> None:
    async def body(c: Client) -> Any:
        listed = (await c.list_prompts()).prompts
        causal = await c.get_prompt("causal_reward_design", {"task": "FetchReach-v4"})
        subset = await c.get_prompt(
            "causal_reward_design", {"task": "FetchPush-v4", "components": "object_velocity, hand_velocity"}
        )
        zero = await c.get_prompt("zero_shot_reward_design", {"task": "FetchReach-v4"})
        return listed, causal, subset, zero

    listed, causal, subset, zero = with_client(ServerConfig(model=push_model), body)
    assert {p.name for p in listed} == {"causal_reward_design", "zero_shot_reward_design"}
    args = {a.name: a.required for p in listed if p.name == "causal_reward_design" for a in p.arguments}
    assert args == {"task": True, "components": False}
    text = causal.messages[0].content.text
    assert "Directive 2 - task-specific selection" in text and f"Caution: {SYNTHETIC_WARNING}" in text
    assert "Task: FetchReach-v4" in causal.messages[1].content.text
    assert "Spurious in this graph: object_velocity." in subset.messages[0].content.text
    assert "causal" not in zero.messages[0].content.text.lower()
    assert "def compute_reward(grip_pos" in zero.messages[1].content.text


def test_resources_serve_graph_mermaid_components_tasks_and_templates(push_model: Path, tmp_path: Path) -> None:
    (tmp_path / "task.j2").write_text("custom task prompt for {{ task_id }}\n")

    async def body(c: Client) -> Any:
        uris = [str(r.uri) for r in (await c.list_resources()).resources]
        read = {u: (await c.read_resource(u)).contents[0] for u in uris}
        prompt = await c.get_prompt("causal_reward_design", {"task": "FetchReach-v4"})
        return uris, read, prompt

    uris, read, prompt = with_client(ServerConfig(model=push_model, templates=tmp_path), body)
    for uri in ("crwm://graph", "crwm://graph.mermaid", "crwm://components", "crwm://tasks", "crwm://templates/task"):
        assert uri in uris
    graph = json.loads(read["crwm://graph"].text)
    assert set(graph["valid"]) == set(VALID) and graph["edges"] and read["crwm://graph"].mime_type == "application/json"
    assert read["crwm://graph.mermaid"].text.startswith("flowchart LR")
    assert len(json.loads(read["crwm://components"].text)["components"]) == 50
    assert "FetchSlide-v4" in {t["id"] for t in json.loads(read["crwm://tasks"].text)}
    assert read["crwm://templates/task"].text == "custom task prompt for {{ task_id }}\n"
    assert "Directive 1" in read["crwm://templates/causal_system"].text
    assert prompt.messages[1].content.text == "custom task prompt for FetchReach-v4\n"


def test_bad_arguments_are_tool_errors_that_say_what_to_do(push_model: Path) -> None:
    cases = [
        ("list_components", {"category": "nope"}, "choose one of"),
        ("list_components", {"category": 5}, "category"),
        ("list_components", {"task": "NoSuchTask-v0"}, "registered tasks"),
        ("query_causal_graph", {"format": "yaml"}, "format"),
        ("query_causal_graph", {"observation_space": {"x": [-3]}}, "observation_space"),
        ("query_causal_graph", {"observation_space": {"not an identifier": [3]}}, "identifier"),
        ("query_causal_graph", {"components": "hand_object_distance"}, "components"),
        ("query_causal_graph", {"components": ["x"] * 201}, "components"),
        ("synthesize_reward", {}, "needs a task or a list of components"),
        ("synthesize_reward", {"components": ["hand_object_distance"]}, "needs an observation_space"),
        ("synthesize_reward", {"task": "FetchPush-v4", "observation_space": {"qpos": [2]}}, "can be computed"),
        ("no_such_tool", {}, "Unknown tool"),
    ]

    async def body(c: Client) -> Any:
        out = [await c.call_tool(name, args) for name, args, _ in cases]
        out.append(await c.call_tool("list_components", {"category": "grasp"}))
        return out

    results = with_client(ServerConfig(model=push_model), body)
    for (name, args, needle), r in zip(cases, results, strict=False):
        assert r.is_error, (name, args)
        assert needle in r.content[0].text, (name, r.content[0].text)
    assert not results[-1].is_error and results[-1].structured_content["components"]


def test_oversized_arguments_are_refused_and_the_server_keeps_answering(push_model: Path) -> None:
    async def body(c: Client) -> Any:
        big_query = await c.call_tool("list_components", {"query": "x" * 20_000})
        big_space = await c.call_tool("query_causal_graph", {"observation_space": {f"o{i}": [3] for i in range(500)}})
        huge_dim = await c.call_tool("synthesize_reward", {"task": "FetchPush-v4", "observation_space": {"a": [10**9]}})
        after = await c.call_tool("query_causal_graph", {"task": "FetchReach-v4"})
        return big_query, big_space, huge_dim, after

    big_query, big_space, huge_dim, after = with_client(ServerConfig(model=push_model), body)
    assert big_query.is_error and "at most 10000 characters" in big_query.content[0].text
    assert big_space.is_error and "observation_space" in big_space.content[0].text
    assert huge_dim.is_error
    assert not after.is_error and after.structured_content["valid"]
    assert MAX_CODE_CHARS == 100_000


def test_missing_artifact_is_a_tool_error_naming_the_fix(tmp_path: Path) -> None:
    async def body(c: Client) -> Any:
        return await c.call_tool("query_causal_graph", {"task": "FetchReach-v4"})

    r = with_client(ServerConfig(model=tmp_path / "absent.json"), body)
    assert r.is_error and "does not exist" in r.content[0].text and "crwm distill" in r.content[0].text


def test_fifty_concurrent_calls_get_their_own_answers(push_model: Path) -> None:
    names = [c for c in VALID + SPURIOUS]
    calls: list[tuple[str, dict[str, Any], Callable[[dict[str, Any]], bool]]] = []
    for i in range(50):
        name = names[i % len(names)]
        if i % 3 == 0:
            calls.append(
                (
                    "list_components",
                    {"query": name.replace("_", " ")},
                    lambda r, n=name: n in [c["name"] for c in r["components"]],
                )
            )
        elif i % 3 == 1:
            calls.append(
                (
                    "query_causal_graph",
                    {"components": [name]},
                    lambda r, n=name: r["names"][0]["name"] == n and (n in r["valid"]) == (n in VALID),
                )
            )
        else:
            space = {"grip_pos": [3], "object_pos": [3], "goal_pos": [3], f"extra{i}": [i + 1]}
            calls.append(
                (
                    "synthesize_reward",
                    {"components": ["hand_object_distance"], "observation_space": space},
                    lambda r, k=f"extra{i}": (
                        k in r["parameters"] and r["terms"][0]["component"] == "hand_object_distance"
                    ),
                )
            )

    async def body(c: Client) -> list[Any]:
        results: list[Any] = [None] * len(calls)

        async def one(i: int) -> None:
            name, args, _ = calls[i]
            results[i] = await c.call_tool(name, args)

        async with anyio.create_task_group() as tg:
            for i in range(len(calls)):
                tg.start_soon(one, i)
        return results

    results = with_client(ServerConfig(model=push_model), body)
    for (name, args, check), r in zip(calls, results, strict=True):
        assert not r.is_error, (name, args, r.content)
        assert check(r.structured_content), (name, args)


def test_validate_reward_code_defaults_spurious_to_the_graph(push_model: Path) -> None:
    pytest.importorskip("crwm.tools.validate")
    from crwm.commands.demo import with_spurious_term
    from crwm.tools.synthesize import synthesize_reward

    good = synthesize_reward(task="FetchPush-v4", model=push_model).code
    bad = with_spurious_term(good, "object_velocity", "np.sqrt(np.sum(object_velp ** 2, axis=-1))")

    async def body(c: Client) -> Any:
        ok = await c.call_tool("validate_reward_code", {"code": good, "task": "FetchPush-v4"})
        flagged = await c.call_tool("validate_reward_code", {"code": bad, "task": "FetchPush-v4"})
        return ok, flagged

    ok, flagged = with_client(ServerConfig(model=push_model), body)
    assert not ok.is_error and ok.structured_content["ok"] is True
    good_verdicts = {v["component"]: v["verdict"] for v in ok.structured_content["verdicts"]}
    assert set(good_verdicts) == set(SPURIOUS)
    assert good_verdicts["object_velocity"] == "pruned" and good_verdicts["object_angular_velocity"] == "pruned"
    assert not flagged.is_error
    bad_verdicts = {v["component"]: v["verdict"] for v in flagged.structured_content["verdicts"]}
    assert bad_verdicts["object_velocity"] == "present" and bad_verdicts["object_angular_velocity"] == "pruned"


def test_hostile_validate_call_then_normal_calls_on_the_same_server(push_model: Path) -> None:
    pytest.importorskip("crwm.tools.validate")
    hostile = [
        "def compute_reward(x):\n    while True:\n        pass\n",
        "def compute_reward(x):\n    a = [0] * (10 ** 10)\n    return a, {}\n",
        "import os\ndef compute_reward(x):\n    os.system('touch /tmp/crwm_pwned')\n    return x, {}\n",
        "def compute_reward(x):\n    return ().__class__.__base__.__subclasses__(), {}\n",
        "x" * (MAX_CODE_CHARS + 1),
    ]

    async def body(c: Client) -> Any:
        bad = [await c.call_tool("validate_reward_code", {"code": h, "spurious": []}) for h in hostile]
        normal = await c.call_tool("query_causal_graph", {"task": "FetchPush-v4"})
        fine = await c.call_tool(
            "validate_reward_code",
            {
                "code": "def compute_reward(x):\n    return x[:, 0], {'x': x[:, 0]}\n",
                "observation_space": {"x": [3]},
                "spurious": [],
            },
        )
        return bad, normal, fine

    bad, normal, fine = with_client(ServerConfig(model=push_model), body)
    for r in bad:
        assert r.is_error or r.structured_content["ok"] is False
    assert not Path("/tmp/crwm_pwned").exists()
    assert not normal.is_error and not fine.is_error and fine.structured_content["ok"] is True


def test_prompt_and_resource_errors_name_the_fix(push_model: Path, tmp_path: Path) -> None:
    from mcp import MCPError

    async def attempt(call: Callable[[], Awaitable[Any]]) -> str:
        try:
            await call()
        except MCPError as e:
            return str(e)
        return "no error"

    async def prompts(c: Client) -> str:
        return await attempt(lambda: c.get_prompt("causal_reward_design", {"task": "NoSuchTask-v0"}))

    async def resources(c: Client) -> list[str]:
        out = [
            await attempt(lambda: c.read_resource("crwm://graph")),
            await attempt(lambda: c.read_resource("crwm://nothing-here")),
        ]
        listed = await c.call_tool("list_components", {"category": "grasp"})
        return [*out, "alive" if not listed.is_error else "dead"]

    assert "registered tasks" in with_client(ServerConfig(model=push_model), prompts)
    graph, unknown, alive = with_client(ServerConfig(model=tmp_path / "absent.json"), resources)
    assert "does not exist" in graph and "crwm distill" in graph
    assert unknown != "no error" and alive == "alive"


def test_evaluate_offline_auc_reads_packaged_trajectories_and_refuses_other_paths(
    push_model: Path, tmp_path: Path
) -> None:
    pytest.importorskip("crwm.tools.auc")
    from crwm.server.server import default_trajectory_root
    from crwm.tools.synthesize import synthesize_reward

    if not (default_trajectory_root() / "FetchPush-v4.parquet").is_file():
        pytest.skip("the packaged FetchPush-v4 trajectories are not installed")
    code = synthesize_reward(task="FetchPush-v4", model=push_model).code
    outside = tmp_path / "elsewhere.parquet"
    outside.write_bytes((default_trajectory_root() / "FetchPush-v4.parquet").read_bytes())
    allowed = tmp_path / "allowed"
    allowed.mkdir()
    (allowed / "push.parquet").write_bytes(outside.read_bytes())

    async def body(c: Client) -> Any:
        listing = json.loads((await c.read_resource("crwm://trajectories")).contents[0].text)
        packaged = await c.call_tool("evaluate_offline_auc", {"code": code, "trajectories": "FetchPush-v4.parquet"})
        refused = await c.call_tool("evaluate_offline_auc", {"code": code, "trajectories": str(outside)})
        escaped = await c.call_tool(
            "evaluate_offline_auc", {"code": code, "trajectories": str(allowed / ".." / "elsewhere.parquet")}
        )
        inside = await c.call_tool(
            "evaluate_offline_auc", {"code": code, "trajectories": str(allowed / "push.parquet")}
        )
        return listing, packaged, refused, escaped, inside

    listing, packaged, refused, escaped, inside = with_client(
        ServerConfig(model=push_model, allow_dirs=(allowed,)), body
    )
    assert "FetchPush-v4.parquet" in listing[str(default_trajectory_root().resolve())]
    assert str(allowed.resolve()) in listing
    assert not packaged.is_error, packaged.content
    r = packaged.structured_content
    assert 0.0 <= r["auc"] <= 1.0 and r["n_success"] > 0 and r["n_failure"] > 0 and r["trajectories"] == []
    assert {c["name"] for c in r["components"]} >= {"hand_object_distance", "object_goal_distance"}
    for bad in (refused, escaped):
        assert bad.is_error and "outside the allowed" in bad.content[0].text
    assert not inside.is_error and inside.structured_content["auc"] == r["auc"]
