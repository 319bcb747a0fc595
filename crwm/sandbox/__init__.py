"""Run reward code from an LLM safely: extraction, restricted compile, a limited warm worker, prune proofs."""

from __future__ import annotations

from crwm.sandbox.extract import extract_reward_code
from crwm.sandbox.host import RewardOutput, Sandbox, default_sandbox, run_reward

__all__ = ["RewardOutput", "Sandbox", "default_sandbox", "extract_reward_code", "run_reward"]
