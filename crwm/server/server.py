"""The crwm MCP server: the tools layer, the reward-design prompts and the graph resources on `MCPServer`.

Every tool is thin: it parses typed arguments, calls the plain function in `crwm.tools`, and returns its
pydantic model (the tool's `outputSchema` and structured content). Errors crwm raises on purpose carry a
sentence on what to do; they reach the agent as tool errors, never as a dead server.
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import anyio.to_thread
from mcp import MCPError
from mcp.server.mcpserver import MCPServer, UserMessage
from mcp.server.mcpserver.exceptions import ResourceError, ToolError
from mcp.types import INVALID_PARAMS, ToolAnnotations
from mcp.types import Tool as MCPTool
from pydantic import Field

from crwm import __version__, tools
from crwm.errors import CRWMError
from crwm.pool import Pool, load_pool
from crwm.prompts import TEMPLATES, render, template_source
from crwm.task import list_tasks
from crwm.tools import ComponentList, GraphQuery, SynthesizedReward
from crwm.tools.model import load_graph

log = logging.getLogger("crwm.server")


def _missing(e: ModuleNotFoundError, *modules: str) -> bool:
    """Whether `e` says one of crwm's own optional parts is absent (and not that something inside it is broken)."""
    return e.name is not None and any(m == e.name or m.startswith(e.name + ".") for m in modules)


# Limits on what one call may send: generous for real reward code and tasks, small enough that a
# runaway client cannot make the server parse megabytes per call.
MAX_CODE_CHARS = 100_000
MAX_NAME_CHARS = 200
MAX_NAMES = 200
MAX_TEXT_CHARS = 10_000

INSTRUCTIONS = """\
crwm serves a Causal Reward World Model (CRWM): a causal graph, distilled from reinforcement-learning runs, \
of which reward components drive task success (the `score` node) and which are spurious correlates.
Design a reward in this order: list_components or query_causal_graph(task=...) to see valid and spurious \
components and the causal topology prompt; write compute_reward(<observation names>) -> (total, components) \
from valid components only (synthesize_reward gives a graph-only starting point); validate_reward_code to \
prove spurious terms have zero effect; evaluate_offline_auc on recorded trajectories to check the reward \
ranks successful trajectories above failed ones. Read every `warnings` field: a synthetic CRWM is an \
illustration, not evidence."""

READ_ONLY = ToolAnnotations(read_only_hint=True, destructive_hint=False, idempotent_hint=True, open_world_hint=False)

Name = Annotated[str, Field(max_length=MAX_NAME_CHARS)]
Names = Annotated[list[Name], Field(max_length=MAX_NAMES)]
Shape = list[Annotated[int, Field(ge=1, le=1_000_000)]] | Annotated[int, Field(ge=1, le=1_000_000)]
ObservationSpace = Annotated[
    dict[Name, Shape],
    Field(
        max_length=MAX_NAMES,
        description='Observation names and per-step shapes without the batch dimension, e.g. {"grip_pos": [3]}.',
    ),
]
Code = Annotated[str, Field(max_length=MAX_CODE_CHARS, description="Python source defining compute_reward.")]


@dataclass(frozen=True)
class ServerConfig:
    """What a server instance serves: the CRWM artifact, pool, prompt templates and readable trajectory roots."""

    model: Path | None = None  # None: the packaged default CRWM
    pool: Path | None = None  # None: the packaged pool
    templates: Path | None = None  # a folder of .j2 files overriding the packaged templates
    allow_dirs: tuple[Path, ...] = field(default_factory=tuple)  # trajectory files are read only inside these


def default_trajectory_root() -> Path:
    """The trajectories shipped with the package (readable without --allow-dir)."""
    return Path(str(resources.files("crwm") / "data" / "trajectories"))


@contextmanager
def _tool_errors() -> Iterator[None]:
    """Errors raised on purpose become tool errors whose text the agent reads and acts on."""
    try:
        yield
    except CRWMError as e:
        raise ToolError(str(e)) from e


@contextmanager
def _prompt_errors() -> Iterator[None]:
    """The SDK hides a failing prompt's message; a protocol error with the message reaches the client."""
    try:
        yield
    except CRWMError as e:
        raise MCPError(code=INVALID_PARAMS, message=str(e)) from e


@contextmanager
def _resource_errors() -> Iterator[None]:
    try:
        yield
    except CRWMError as e:
        raise ResourceError(str(e)) from e


class CRWMServer(MCPServer):
    """`MCPServer` whose sandbox-backed tools register once their modules have loaded, in the background.

    Those modules import torch and sympy (seconds); the other tools, the prompts and the resources do
    not wait for them, so a client's first request is answered at once. Listing the tools, or calling
    one that is not registered yet, waits until loading has finished, so no client sees a partial list.
    """

    def __init__(self, *args: Any, load_sandbox_tools: Callable[[], None], **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._load_sandbox_tools = load_sandbox_tools
        self._loading = threading.Lock()
        self._loaded = threading.Event()

    def start_loading(self) -> None:
        threading.Thread(target=self._load, name="crwm-sandbox-tools", daemon=True).start()

    def _load(self) -> None:
        with self._loading:
            if self._loaded.is_set():
                return
            try:
                self._load_sandbox_tools()
            except Exception:  # a broken optional part must not take the other tools down
                log.exception("the sandbox-backed tools could not be loaded; the server offers the others.")
            finally:
                self._loaded.set()

    async def _ready(self) -> None:
        if not self._loaded.is_set():
            await anyio.to_thread.run_sync(self._load)

    async def list_tools(self) -> list[MCPTool]:
        await self._ready()
        return await super().list_tools()

    async def call_tool(self, name: str, arguments: dict[str, Any], context: Any = None) -> Any:
        if self._tool_manager.get_tool(name) is None:
            await self._ready()
        return await super().call_tool(name, arguments, context)


def create_server(config: ServerConfig | None = None) -> MCPServer:
    """The MCP server for `config`: tools, prompts and resources; nothing is computed until a request asks."""
    config = config or ServerConfig()
    model = config.model
    templates = config.templates
    roots = (*config.allow_dirs, default_trajectory_root())
    pool: Pool | None = load_pool(config.pool) if config.pool is not None else None

    server = CRWMServer(
        "crwm",
        version=__version__,
        instructions=INSTRUCTIONS,
        log_level="WARNING",
        load_sandbox_tools=lambda: _register_sandbox_tools(server, model, roots),
    )

    @server.tool(annotations=READ_ONLY)
    def list_components(
        category: Annotated[str | None, Field(max_length=MAX_NAME_CHARS, description="Only this category.")] = None,
        task: Annotated[str | None, Field(max_length=MAX_NAME_CHARS, description="Only a task's components.")] = None,
        query: Annotated[
            str | None, Field(max_length=MAX_TEXT_CHARS, description="Words matched in name, aliases, description.")
        ] = None,
    ) -> ComponentList:
        """The pool of atomic reward components (name, category, shape, sense, aliases), optionally filtered."""
        with _tool_errors():
            return tools.list_components(category=category, task=task, query=query, pool=pool)

    @server.tool(annotations=READ_ONLY)
    def query_causal_graph(
        components: Annotated[
            Names | None, Field(description="Component names (task-specific names are normalized onto the pool).")
        ] = None,
        task: Annotated[str | None, Field(max_length=MAX_NAME_CHARS, description="A registered task id.")] = None,
        observation_space: ObservationSpace | None = None,
        format: Literal["triplets", "mermaid", "json"] = "triplets",
        description: Annotated[
            str | None, Field(max_length=MAX_TEXT_CHARS, description="Task description for the task prompt.")
        ] = None,
    ) -> GraphQuery:
        """What the CRWM says about components or a task: active edges with weights and signs, tau,
        valid / spurious / not_covered components, the task subgraph and the rendered causal topology prompt."""
        with _tool_errors():
            return tools.query_causal_graph(
                components=components,
                task=task,
                observation_space=observation_space,
                format=format,
                model=model,
                template_dir=templates,
                description=description,
            )

    @server.tool(annotations=READ_ONLY)
    def synthesize_reward(
        task: Annotated[str | None, Field(max_length=MAX_NAME_CHARS, description="A registered task id.")] = None,
        components: Annotated[Names | None, Field(description="Components to consider (default: the task's).")] = None,
        observation_space: ObservationSpace | None = None,
    ) -> SynthesizedReward:
        """A reward written from the graph alone, without an LLM: valid components only, coefficients from their
        normalized causal effect on score and their sense, spurious ones absent. A starting point and a reference."""
        with _tool_errors():
            return tools.synthesize_reward(
                task=task, components=components, observation_space=observation_space, model=model, pool=pool
            )

    @server.prompt(title="Causal reward design")
    def causal_reward_design(task: str, components: str = "") -> list[UserMessage]:
        """The causal topology prompt (causal pruning + task-specific selection) and the task prompt for a task.

        `components`: optional comma-separated names to query instead of the task's own components.
        """
        names = [c.strip() for c in components.split(",") if c.strip()] or None
        with _prompt_errors():
            q = tools.query_causal_graph(components=names, task=task, model=model, template_dir=templates)
        causal = q.prompt + "".join(f"\nCaution: {w}\n" for w in q.warnings)
        return [UserMessage(causal), UserMessage(q.task_prompt or "")]

    @server.prompt(title="Reward design without the CRWM")
    def zero_shot_reward_design(task: str) -> list[UserMessage]:
        """The zero-shot baseline prompt (no causal graph) and the task prompt: the comparison the paper makes."""
        with _prompt_errors():
            q = tools.query_causal_graph(task=task, model=model, template_dir=templates)
            system = render("zero_shot_system", templates)
        return [UserMessage(system), UserMessage(q.task_prompt or "")]

    @server.resource("crwm://graph", name="graph", mime_type="application/json")
    def graph_resource() -> str:
        """The whole thresholded CRWM graph: edges with weights and signs, tau, valid and spurious variables."""
        with _resource_errors():
            return tools.query_causal_graph(format="json", model=model, template_dir=templates).model_dump_json(
                indent=1
            )

    @server.resource("crwm://graph.mermaid", name="graph.mermaid", mime_type="text/vnd.mermaid")
    def graph_mermaid_resource() -> str:
        """The whole CRWM graph as a Mermaid flowchart."""
        with _resource_errors():
            return tools.query_causal_graph(format="mermaid", model=model, template_dir=templates).mermaid or ""

    @server.resource("crwm://components", name="components", mime_type="application/json")
    def components_resource() -> str:
        """The component pool."""
        with _resource_errors():
            return tools.list_components(pool=pool).model_dump_json(indent=1)

    @server.resource("crwm://tasks", name="tasks", mime_type="application/json")
    def tasks_resource() -> str:
        """The registered tasks: description, observation space, components, success key."""
        return json.dumps([t.model_dump() for t in list_tasks()], indent=1)

    @server.resource("crwm://trajectories", name="trajectories", mime_type="application/json")
    def trajectories_resource() -> str:
        """The directories evaluate_offline_auc may read, and the trajectory files directly inside them."""
        listing = {
            str(r): sorted(p.name for p in r.iterdir()) if r.is_dir() else [] for r in (x.resolve() for x in roots)
        }
        return json.dumps(listing, indent=1)

    for template in TEMPLATES:
        server.resource(
            f"crwm://templates/{template}",
            name=f"templates/{template}",
            mime_type="text/x-jinja2",
            description=f"The Jinja2 source of the {template} prompt template (after --templates overrides).",
        )(_template_reader(template, templates))

    server.start_loading()
    return server


def _template_reader(name: str, templates: Path | None) -> Callable[[], str]:
    def read() -> str:
        with _resource_errors():
            return template_source(name, templates)

    return read


def _register_sandbox_tools(server: MCPServer, model: Path | None, roots: tuple[Path, ...]) -> None:
    """The tools that run reward code: their modules import the sandbox (and torch), so they load apart."""
    try:
        import crwm.tools.validate as validate_module
    except ModuleNotFoundError as e:
        if not _missing(e, "crwm.tools.validate", "crwm.sandbox"):
            raise
        log.warning("validate_reward_code is not available (%s); the server does not offer it.", e)
    else:

        def validate_reward_code(
            code: Code,
            spurious: Annotated[
                Names | None,
                Field(
                    description="Components that must have zero effect (default: the graph's spurious ones, "
                    "among the task's components when a task is given)."
                ),
            ] = None,
            observation_space: ObservationSpace | None = None,
            task: Annotated[
                str | None,
                Field(
                    max_length=MAX_NAME_CHARS,
                    description="A registered task: its observation space and which observation carries which "
                    "component, so that each spurious one can be perturbed alone.",
                ),
            ] = None,
        ) -> Any:
            """Check reward code in the sandbox: the reward contract, and a proof that every spurious component
            has zero effect on the total (static data flow + dynamic perturbation). Never runs code unsandboxed."""
            with _tool_errors():
                if spurious is None:
                    spurious = (
                        tools.query_causal_graph(task=task, model=model).spurious
                        if task is not None
                        else load_graph(model).classify().spurious
                    )
                return validate_module.validate_reward_code(
                    code, spurious=spurious, observation_space=observation_space, task=task
                )

        # The report type lives in the module just imported; the SDK derives the outputSchema from it.
        validate_reward_code.__annotations__["return"] = validate_module.ValidationReport
        server.add_tool(validate_reward_code, annotations=READ_ONLY)

    try:
        import crwm.tools.auc as auc_module
    except ModuleNotFoundError as e:
        if not _missing(e, "crwm.tools.auc"):
            raise
        log.warning("evaluate_offline_auc is not available (%s); the server does not offer it.", e)
    else:

        def evaluate_offline_auc(
            code: Code,
            trajectories: Annotated[
                str,
                Field(
                    max_length=4096,
                    description="A step-table file or folder inside an allowed directory; a relative name such as "
                    "'FetchPush-v4.parquet' is looked up in each (crwm://trajectories lists them).",
                ),
            ],
            success_key: Annotated[str | None, Field(max_length=MAX_NAME_CHARS)] = None,
            task: Annotated[
                str | None, Field(max_length=MAX_NAME_CHARS, description="The task, when the files hold several.")
            ] = None,
            include_trajectories: Annotated[
                bool, Field(description="Also list R̄ of every trajectory (long for big sets).")
            ] = False,
        ) -> Any:
            """Offline alignment of reward code: ROC AUC of its time-normalized mean reward between successful and
            failed recorded trajectories (0.5 = chance), with a bootstrap interval and per-component AUCs."""
            with _tool_errors():
                return auc_module.evaluate_offline_auc(
                    code,
                    trajectories,
                    success_key=success_key,
                    task=task,
                    allowed_roots=list(roots),
                    include_trajectories=include_trajectories,
                )

        # The report type lives in the module just imported; the SDK derives the outputSchema from it.
        evaluate_offline_auc.__annotations__["return"] = auc_module.OfflineAUCReport
        server.add_tool(evaluate_offline_auc, annotations=READ_ONLY)
