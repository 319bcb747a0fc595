"""The tools: plain typed functions shared by the MCP server and the CLI (the only place they meet the core)."""

from __future__ import annotations

from crwm.tools.components import ComponentList, list_components
from crwm.tools.graph import GraphQuery, query_causal_graph
from crwm.tools.synthesize import SynthesizedReward, synthesize_reward

__all__ = [
    "ComponentList",
    "GraphQuery",
    "SynthesizedReward",
    "list_components",
    "query_causal_graph",
    "synthesize_reward",
]
