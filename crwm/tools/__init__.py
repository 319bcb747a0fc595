"""The crwm tools as plain typed functions (pydantic in and out), shared by the MCP server and the CLI."""

from __future__ import annotations

from crwm.tools.validate import ValidationReport, validate_reward_code

__all__ = ["ValidationReport", "validate_reward_code"]
