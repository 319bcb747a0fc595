"""The tools: plain typed functions shared by the MCP server and the CLI (the only place they meet the core).

The tools that run reward code (`validate_reward_code`, `evaluate_offline_auc`) import the sandbox, and
with it torch and sympy; they load on first use, so that importing `crwm.tools` stays fast.
"""

from __future__ import annotations

import importlib
from typing import Any

from crwm.tools.components import ComponentList, list_components
from crwm.tools.graph import GraphQuery, query_causal_graph
from crwm.tools.synthesize import SynthesizedReward, synthesize_reward

_ON_FIRST_USE = {
    "ValidationReport": "crwm.tools.validate",
    "validate_reward_code": "crwm.tools.validate",
    "OfflineAUCReport": "crwm.tools.auc",
    "evaluate_offline_auc": "crwm.tools.auc",
}

__all__ = [
    "ComponentList",
    "GraphQuery",
    "OfflineAUCReport",
    "SynthesizedReward",
    "ValidationReport",
    "evaluate_offline_auc",
    "list_components",
    "query_causal_graph",
    "synthesize_reward",
    "validate_reward_code",
]


def __getattr__(name: str) -> Any:
    if name in _ON_FIRST_USE:
        return getattr(importlib.import_module(_ON_FIRST_USE[name]), name)
    raise AttributeError(f"module 'crwm.tools' has no attribute {name!r}")
