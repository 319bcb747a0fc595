"""`query_causal_graph`: active edges, tau, valid / spurious / not_covered, a task's subgraph and its prompt."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, Field

from crwm.errors import InputError
from crwm.export import to_mermaid
from crwm.normalize import normalize_name
from crwm.prompts import render_causal_prompt, render_task_prompt
from crwm.task import get_task, parse_observation_space
from crwm.tools.model import load_graph, provenance_warnings

GraphFormat = Literal["triplets", "mermaid", "json"]


class EdgeOut(BaseModel):
    source: str
    target: str
    weight: float = Field(description="Edge score relative to the strongest active edge, in [0, 1].")
    sign: int = Field(description="+1 or -1: the sign of the causal effect in M_inv.")


class NameMapping(BaseModel):
    name: str
    component: str | None
    method: str
    confidence: float


class GraphQuery(BaseModel):
    """What the CRWM says about a set of components (or a task, or the whole graph)."""

    score: str
    tau: float = Field(description="The 2-means threshold on edge scores, computed once on the global graph.")
    valid: list[str] = Field(description="Components with a directed path to score: keep them.")
    spurious: list[str] = Field(description="CRWM variables without a path to score: give them coefficient 0.")
    not_covered: list[str] = Field(description="Names the CRWM does not know: neither confirmed nor pruned.")
    names: list[NameMapping] = Field(default_factory=list, description="How the given names mapped onto the pool.")
    subgraph_nodes: list[str]
    edges: list[EdgeOut] = Field(default_factory=list)
    triplets: list[list[Any]] = Field(default_factory=list, description="[source, target, weight, sign]")
    mermaid: str | None = None
    prompt: str = Field(description="The rendered causal topology prompt (system directives + graph).")
    task_prompt: str | None = Field(
        default=None, description="The task prompt, when a task or observation space is given."
    )
    provenance: str
    warnings: list[str] = Field(default_factory=list)


def query_causal_graph(
    components: Sequence[str] | None = None,
    task: str | None = None,
    observation_space: Mapping[str, Any] | None = None,
    format: GraphFormat = "triplets",
    model: str | Path | None = None,
    template_dir: str | Path | None = None,
    description: str | None = None,
) -> GraphQuery:
    """Query the CRWM for `components` (task-specific names are normalized onto the pool) or a registered `task`.

    With neither, the whole graph. `format` chooses how edges come back: triplets, mermaid text, or JSON objects.
    """
    if format not in ("triplets", "mermaid", "json"):
        raise InputError(f"format {format!r} is not one of triplets, mermaid, json.")
    graph = load_graph(model)
    art = graph.artifact
    task_id = None
    if task is not None:
        spec = get_task(task)
        task_id, description = spec.id, description or spec.description
        if components is None:
            components = spec.components
        if observation_space is None:
            observation_space = spec.observation_space
    names: list[NameMapping] = []
    if components is not None:
        if isinstance(components, str) or not all(isinstance(c, str) for c in components):
            raise InputError('components must be a list of names, e.g. ["hand_object_distance", "object_velocity"].')
        resolved = []
        for c in components:
            if c in graph.index:
                resolved.append(c)
                names.append(NameMapping(name=c, component=c, method="exact", confidence=1.0))
                continue
            m = normalize_name(c)
            names.append(NameMapping(name=c, component=m.component, method=m.method, confidence=m.confidence))
            resolved.append(m.component if m.component is not None else c)
        cls = graph.classify(resolved)
        nodes = graph.subgraph_nodes(resolved)
    else:
        cls = graph.classify()
        nodes = list(art.variables)
    edges = graph.edges(nodes)
    triplets = [e.triplet() for e in edges]
    prompt = render_causal_prompt(triplets, cls.valid, cls.spurious, graph.score, template_dir)
    task_prompt = None
    if observation_space is not None:
        space = parse_observation_space(observation_space)
        task_prompt = render_task_prompt(task_id or "custom", description or "", space, template_dir)
    return GraphQuery(
        score=graph.score,
        tau=graph.tau,
        valid=cls.valid,
        spurious=cls.spurious,
        not_covered=cls.not_covered,
        names=names,
        subgraph_nodes=nodes,
        edges=[EdgeOut(source=e.source, target=e.target, weight=e.weight, sign=e.sign) for e in edges]
        if format == "json"
        else [],
        triplets=triplets if format in ("triplets", "json") else [],
        mermaid=to_mermaid(graph, nodes) if format == "mermaid" else None,
        prompt=prompt,
        task_prompt=task_prompt,
        provenance=art.provenance.kind,
        warnings=provenance_warnings(art),
    )
