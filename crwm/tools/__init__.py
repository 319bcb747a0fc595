"""The tools: plain typed functions shared by the MCP server and the CLI (the only place they meet the core)."""

from __future__ import annotations

from crwm.tools.components import ComponentList, list_components
from crwm.tools.graph import GraphQuery, query_causal_graph
from crwm.tools.validate import ValidationReport, validate_reward_code

__all__ = [
    "ComponentList",
    "GraphQuery",
    "ValidationReport",
    "list_components",
    "query_causal_graph",
    "validate_reward_code",
]
