"""Extraction of reward code from LLM replies: fenced or bare, helpers and constants kept."""

from __future__ import annotations

import pytest

from crwm.errors import SandboxError
from crwm.sandbox import extract_reward_code

HELPER_REPLY = """Here is the reward. First a helper:

```python
import torch

DIST_SCALE = 0.05

def _smooth(d: torch.Tensor, temp: float) -> torch.Tensor:
    return torch.exp(-d / temp)
```

And the reward itself:

```python
def compute_reward(object_pos, goal_pos):
    d = torch.norm(object_pos - goal_pos, dim=-1)
    r = _smooth(d, DIST_SCALE)
    return r, {"object_goal_distance": r}
```
The coefficients were chosen from the causal graph.
"""


def test_single_fenced_block_keeps_constants_above_the_last_def() -> None:
    reply = (
        "Sure!\n```python\nimport numpy as np\nTEMP = 0.5\n\ndef helper(x):\n    return np.exp(-x / TEMP)\n\n"
        "def compute_reward(obs):\n    d = obs['d'][:, 0]\n    return helper(d), {'d': d}\n```\nDone."
    )
    code = extract_reward_code(reply)
    assert "TEMP = 0.5" in code and "def helper" in code and "def compute_reward" in code
    assert "Sure" not in code and "Done" not in code


def test_helpers_in_an_earlier_block_are_prepended() -> None:
    code = extract_reward_code(HELPER_REPLY)
    assert code.index("DIST_SCALE = 0.05") < code.index("def compute_reward")
    assert "def _smooth" in code
    compile(code, "<test>", "exec")


def test_last_block_defining_compute_reward_wins() -> None:
    reply = (
        "```python\ndef compute_reward(a):\n    return a, {}\n```\nRevised:\n"
        "```py\ndef compute_reward(a):\n    return 2 * a, {}\n```"
    )
    assert "2 * a" in extract_reward_code(reply)


def test_bare_code_with_prose_around_it() -> None:
    reply = (
        "The reward below uses the distance.\n\nimport torch\n\ndef compute_reward(x):\n"
        "    return -x.norm(dim=-1), {}\n\nThis should work well."
    )
    code = extract_reward_code(reply)
    assert code.startswith("import torch") and "This should" not in code
    compile(code, "<test>", "exec")


def test_json_block_is_not_code() -> None:
    reply = '```json\n{"a": 1}\n```\n```python\ndef compute_reward(a):\n    return a, {}\n```'
    assert extract_reward_code(reply).startswith("def compute_reward")


@pytest.mark.parametrize("reply", ["", "no code here", "```python\ndef reward(x):\n    return x\n```"])
def test_missing_compute_reward_is_a_clear_error(reply: str) -> None:
    with pytest.raises(SandboxError, match="compute_reward"):
        extract_reward_code(reply)
