"""Reward code out of an LLM reply: fenced blocks or bare code, helpers and constants kept.

A peer's extractor keeps only the text from the last `def` on, which drops helper functions and
module-level constants the reward needs. Here the block that defines `compute_reward` is kept whole,
and earlier blocks are prepended when they define names the reward uses but does not define.
"""

from __future__ import annotations

import ast
import re

from crwm.errors import SandboxError
from crwm.task import REWARD_FUNCTION

FENCE = re.compile(r"^[ \t]*(```+|~~~+)[ \t]*([\w+#.-]*)[^\n]*\n(.*?)^[ \t]*\1[ \t]*$", re.M | re.S)
CODE_START = re.compile(r"^(import |from \w|def |async def |@|class |[A-Za-z_][\w, ]*\s*(:[^=]+)?=[^=]|#)")
NON_PYTHON = frozenset({"json", "yaml", "bash", "sh", "shell", "console", "text", "txt", "markdown", "md"})


def extract_reward_code(text: str) -> str:
    """The reward code in `text`: the block defining compute_reward (plus blocks it needs), or bare code.

    Raises SandboxError when no `def compute_reward` can be found.
    """
    if not isinstance(text, str) or not text.strip():
        raise SandboxError("the reply is empty; it must contain a Python function compute_reward.")
    blocks = [m.group(3) for m in FENCE.finditer(text) if m.group(2).lower() not in NON_PYTHON]
    if blocks:
        return _from_blocks(blocks)
    return _from_bare(text)


def _defines_reward(source: str) -> bool:
    return re.search(rf"^\s*def\s+{REWARD_FUNCTION}\s*\(", source, re.M) is not None


def _from_blocks(blocks: list[str]) -> str:
    with_reward = [i for i, b in enumerate(blocks) if _defines_reward(b)]
    if not with_reward:
        raise SandboxError(
            f"none of the {len(blocks)} code blocks in the reply defines {REWARD_FUNCTION}; "
            f"ask for a function named {REWARD_FUNCTION}."
        )
    chosen = with_reward[-1]  # a later block is a revision of an earlier one
    code = blocks[chosen].strip("\n")
    needed = _free_names(code)
    prefix: list[str] = []
    for block in blocks[:chosen]:
        if _defines_reward(block):
            continue
        defined = _top_level_names(block)
        if defined & needed:
            prefix.append(block.strip("\n"))
    return "\n\n".join([*prefix, code]) + "\n"


def _from_bare(text: str) -> str:
    lines = text.splitlines()
    starts = [i for i, line in enumerate(lines) if CODE_START.match(line)]
    reward_line = next((i for i, line in enumerate(lines) if _defines_reward(line)), None)
    if reward_line is None:
        raise SandboxError(f"the reply has no `def {REWARD_FUNCTION}(...)`; it must define that function.")
    for start in [i for i in starts if i <= reward_line]:
        for end in range(len(lines), reward_line, -1):
            candidate = "\n".join(lines[start:end]).strip("\n")
            try:
                ast.parse(candidate)
            except SyntaxError:
                continue
            return candidate + "\n"
    raise SandboxError(
        f"the text around `def {REWARD_FUNCTION}` is not valid Python; put the code in a ```python block."
    )


def _top_level_names(source: str) -> set[str]:
    try:
        tree = ast.parse(source)
    except SyntaxError:
        return set()
    names: set[str] = set()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names |= {n.id for t in targets for n in ast.walk(t) if isinstance(n, ast.Name)}
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names |= {(a.asname or a.name).split(".")[0] for a in node.names}
    return names


def _free_names(source: str) -> set[str]:
    """Names the code loads but never defines at top level (approximate, enough to pick helper blocks)."""
    try:
        tree = ast.parse(source)
    except SyntaxError:
        return set()
    loaded = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Load)}
    return loaded - _top_level_names(source)
