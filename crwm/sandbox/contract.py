"""Reward-contract checks: which observations the code reads, sample inputs for them, and the output shape.

The contract (crwm.task) is `compute_reward(**obs)` or `compute_reward(obs)`, each value with a
leading batch dimension, returning `(total, components)`. These functions read it off the AST
(no code runs here) and check what a call returned.
"""

from __future__ import annotations

import ast
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from crwm.errors import SandboxError
from crwm.normalize import normalize_name
from crwm.pool import Pool, load_pool
from crwm.task import REWARD_FUNCTION

FILENAME = "<reward>"
MAX_CODE_CHARS = 200_000
MAX_COMPONENTS = 64
DEFAULT_SHAPE = [3]


@dataclass
class InputsRead:
    """What a reward function reads: parameter names, or the keys it takes from its `obs` dict."""

    names: list[str]
    takes_dict: bool
    dynamic_keys: bool = False  # obs[...] with a computed key, or obs passed on whole
    lines: dict[str, list[int]] = field(default_factory=dict)


@dataclass
class CodeProblem:
    """One compile-time problem with where it is and how to fix it."""

    message: str
    line: int | None = None
    col: int | None = None
    fix: str = ""


def parse_reward(code: str) -> tuple[ast.Module | None, list[CodeProblem]]:
    """Parse reward code; syntax errors come back as problems with line and column."""
    if len(code) > MAX_CODE_CHARS:
        return None, [
            CodeProblem(
                f"reward code has {len(code)} characters, more than {MAX_CODE_CHARS}",
                fix="Send only the reward function and its helpers.",
            )
        ]
    try:
        tree = ast.parse(code, filename=FILENAME)
    except SyntaxError as e:
        return None, [CodeProblem(f"syntax error: {e.msg}", e.lineno, e.offset, "Fix the Python syntax at that line.")]
    except (ValueError, RecursionError, MemoryError) as e:
        return None, [
            CodeProblem(
                f"the code cannot be parsed ({type(e).__name__}: {e})",
                fix="Send plain Python source without null bytes or extreme nesting.",
            )
        ]
    problems: list[CodeProblem] = []
    if not any(isinstance(n, ast.FunctionDef) and n.name == REWARD_FUNCTION for n in tree.body):
        problems.append(
            CodeProblem(
                f"no top-level function named {REWARD_FUNCTION}",
                fix=f"Define `def {REWARD_FUNCTION}(...)` at module level returning (total, components).",
            )
        )
    return tree, problems


def reward_function(tree: ast.Module) -> ast.FunctionDef:
    for node in tree.body:
        if isinstance(node, ast.FunctionDef) and node.name == REWARD_FUNCTION:
            return node
    raise SandboxError(f"no top-level function named {REWARD_FUNCTION}; define it at module level.")


def inputs_read(tree: ast.Module) -> InputsRead:
    """The observation names `compute_reward` reads, with the lines that read them."""
    fn = reward_function(tree)
    params = [a.arg for a in (*fn.args.posonlyargs, *fn.args.args, *fn.args.kwonlyargs)]
    if params != ["obs"]:
        lines: dict[str, list[int]] = {p: [] for p in params}
        for node in ast.walk(fn):
            if isinstance(node, ast.Name) and node.id in lines and isinstance(node.ctx, ast.Load):
                lines[node.id].append(node.lineno)
        return InputsRead(params, False, lines={k: sorted(set(v)) for k, v in lines.items()})
    keys: dict[str, list[int]] = {}
    dynamic = False
    parents = {child: parent for parent in ast.walk(fn) for child in ast.iter_child_nodes(parent)}
    for node in ast.walk(fn):
        if not (isinstance(node, ast.Name) and node.id == "obs" and isinstance(node.ctx, ast.Load)):
            continue
        key = obs_key(node, parents)
        if key is None:
            dynamic = True
        else:
            keys.setdefault(key, []).append(node.lineno)
    return InputsRead(list(keys), True, dynamic, {k: sorted(set(v)) for k, v in keys.items()})


def obs_key(node: ast.Name, parents: Mapping[ast.AST, ast.AST]) -> str | None:
    """The constant key of `obs["k"]` or `obs.get("k", ...)` at this use of `obs`, else None."""
    parent = parents.get(node)
    if isinstance(parent, ast.Subscript) and parent.value is node:
        s = parent.slice
        if isinstance(s, ast.Constant) and isinstance(s.value, str):
            return s.value
        return None
    if isinstance(parent, ast.Attribute) and parent.attr == "get":
        call = parents.get(parent)
        if isinstance(call, ast.Call) and call.args and isinstance(call.args[0], ast.Constant):
            value = call.args[0].value
            return value if isinstance(value, str) else None
    return None


def sample_shapes(
    names: list[str], observation_space: Mapping[str, list[int]] | None, pool: Pool | None = None
) -> tuple[dict[str, list[int]], dict[str, str]]:
    """Per-step shapes for the names: from the observation space, else from the pool, else [3].

    Returns (shapes, notes) where notes says for each name not in the space where its shape came from.
    """
    pool = pool or load_pool()
    shapes: dict[str, list[int]] = {}
    notes: dict[str, str] = {}
    for name in names:
        if observation_space is not None and name in observation_space:
            shapes[name] = list(observation_space[name]) or [1]
            continue
        m = normalize_name(name, pool)
        if m.component is not None:
            shapes[name] = list(pool.get(m.component).shape)
            notes[name] = f"shape {shapes[name]} from pool component {m.component}"
        else:
            shapes[name] = list(DEFAULT_SHAPE)
            notes[name] = f"no pool component matches; assumed shape {DEFAULT_SHAPE}"
    return shapes, notes


def sample_inputs(shapes: Mapping[str, list[int]], batch: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Random float64 observations with a leading batch dimension (distinct values per row)."""
    rng = np.random.default_rng(seed)
    return {k: rng.normal(size=(batch, *shape)) for k, shape in shapes.items()}


def as_batch_array(value: Any, batch: int, what: str) -> tuple[np.ndarray, bool]:
    """A returned total or component as float64 shape (batch,), and whether it was a broadcast scalar."""
    if hasattr(value, "detach") and hasattr(value, "cpu"):
        value = value.detach().cpu().numpy()
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise SandboxError(f"{what} is a {type(value).__name__}, not a number or array; return arrays.") from None
    if a.ndim == 0:
        return np.full(batch, float(a)), True
    if a.shape == (batch, 1):
        a = a[:, 0]
    if a.shape != (batch,):
        raise SandboxError(
            f"{what} has shape {tuple(a.shape)} for a batch of {batch}; it must have shape ({batch},): "
            "one value per step (reduce per-step vectors with sum/norm over the last axis, "
            "not over the batch)."
        )
    return a, False


def check_output(out: Any, batch: int) -> tuple[np.ndarray, dict[str, np.ndarray], list[str]]:
    """Check `(total, components)` and bring every term to float64 shape (batch,); returns warnings too."""
    if not (isinstance(out, tuple) and len(out) == 2 and isinstance(out[1], dict)):
        raise SandboxError(
            "compute_reward must return a tuple (total, components) where components is a dict of named "
            f"reward terms; it returned {type(out).__name__}."
        )
    total, scalar = as_batch_array(out[0], batch, "the total reward")
    if scalar and batch > 1:
        raise SandboxError(
            f"the total reward is a single number for a batch of {batch}; return one value per step, shape ({batch},)."
        )
    if len(out[1]) > MAX_COMPONENTS:
        raise SandboxError(f"components has {len(out[1])} entries; return at most {MAX_COMPONENTS} named terms.")
    components: dict[str, np.ndarray] = {}
    warnings: list[str] = []
    for key, value in out[1].items():
        if not isinstance(key, str) or not key or len(key) > 200:
            raise SandboxError(f"component key {key!r} is not a short string; name each term with a string.")
        components[key], broadcast = as_batch_array(value, batch, f"component {key!r}")
        if broadcast and batch > 1:
            warnings.append(f"component {key!r} is a constant; it was repeated over the batch.")
    return total, components, warnings
