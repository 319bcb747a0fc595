"""The tools: plain typed functions shared by the MCP server and the CLI (the only place they meet the core)."""

from __future__ import annotations

from crwm.tools.components import ComponentList, list_components
from crwm.tools.graph import GraphQuery, query_causal_graph

__all__ = ["ComponentList", "GraphQuery", "list_components", "query_causal_graph"]
