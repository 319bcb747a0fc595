"""Restricted compile of reward code (RestrictedPython) and the guarded globals it runs with.

Before RestrictedPython sees the code, a small AST pass rewrites what it rejects although it is
harmless and common in reward code: annotated assignments (`x: float = 1.0`) lose the annotation
and `x[i] += v` becomes `x[i] = x[i] + v`.
"""

from __future__ import annotations

import ast
import builtins
import copy
from functools import lru_cache
from typing import Any

from RestrictedPython import RestrictingNodeTransformer, compile_restricted_exec, safe_builtins
from RestrictedPython.Guards import guarded_iter_unpack_sequence, guarded_unpack_sequence

from crwm.errors import SandboxError
from crwm.sandbox.contract import FILENAME, CodeProblem, parse_reward
from crwm.sandbox.namespace import (
    SandboxViolation,
    StandIn,
    build_modules,
    guarded_getattr,
    guarded_write,
    inplace_var,
)
from crwm.task import REWARD_FUNCTION


class _Rewrite(ast.NodeTransformer):
    """Rewrite harmless constructs RestrictedPython rejects; reject classes with a clear message."""

    def __init__(self) -> None:
        self.problems: list[CodeProblem] = []

    def visit_AnnAssign(self, node: ast.AnnAssign) -> ast.AST | None:
        if node.value is None:
            return None
        return ast.copy_location(ast.Assign(targets=[node.target], value=node.value), node)

    def visit_AugAssign(self, node: ast.AugAssign) -> ast.AST:
        self.generic_visit(node)
        if isinstance(node.target, (ast.Subscript, ast.Attribute)):
            load = copy.deepcopy(node.target)
            load.ctx = ast.Load()
            value = ast.BinOp(left=load, op=node.op, right=node.value)
            return ast.copy_location(ast.Assign(targets=[node.target], value=value), node)
        return node

    def visit_ClassDef(self, node: ast.ClassDef) -> ast.AST:
        self.problems.append(
            CodeProblem(
                "class definitions are not supported in reward code",
                node.lineno,
                node.col_offset,
                "Write plain functions; keep state in local variables.",
            )
        )
        return node


class _RewardPolicy(RestrictingNodeTransformer):
    """RestrictedPython's policy, but private helper names (`_helper`, `_dist`) are allowed as variables.

    Only names with a leading underscore that are neither dunder nor of RestrictedPython's own
    `_name_` form (its guards: `_getattr_`, `_write_`, ...) or its print collector are let through;
    attribute names starting with `_` stay forbidden.
    """

    def check_name(self, node: Any, name: str | None, allow_magic_methods: bool = False) -> None:
        if (
            name is not None
            and name.startswith("_")
            and not name.startswith("__")
            and not name.endswith("_")
            and not name.startswith("_print")
            and len(name) > 1
        ):
            return
        super().check_name(node, name, allow_magic_methods)


def compile_reward(code: str) -> tuple[Any, list[CodeProblem]]:
    """Restricted-compile reward code; returns (code object or None, problems)."""
    tree, problems = parse_reward(code)
    if tree is None:
        return None, problems
    rewrite = _Rewrite()
    try:
        tree = ast.fix_missing_locations(rewrite.visit(tree))
        result = compile_restricted_exec(tree, filename=FILENAME, policy=_RewardPolicy)
    except (RecursionError, MemoryError) as e:
        return None, [
            *problems,
            CodeProblem(f"the code is too deeply nested to compile ({type(e).__name__})"),
        ]
    problems += rewrite.problems
    for msg in result.errors:
        line = _line_of(msg)
        problems.append(CodeProblem(msg, line, None, _fix_for(msg)))
    if problems:
        return None, problems
    return result.code, []


def _line_of(msg: str) -> int | None:
    if msg.startswith("Line "):
        head = msg[5:].split(":", 1)[0]
        if head.isdigit():
            return int(head)
    return None


def _fix_for(msg: str) -> str:
    if 'starts with "_"' in msg or "invalid variable name" in msg or "invalid attribute name" in msg:
        return "Names and attributes starting with an underscore are not allowed; rename or use a public API."
    if "restricted name" in msg:
        return "Frame, code and generator internals are not reachable from reward code."
    if "not allowed" in msg:
        return "Rewrite this statement with plain assignments, arithmetic and array functions."
    return "Rewrite this construct as plain arithmetic on the observations."


def _make_import(modules: dict[str, StandIn]) -> Any:
    def guarded_import(name: str, globals: Any = None, locals: Any = None, fromlist: Any = (), level: int = 0) -> Any:
        if level or name not in modules:
            raise SandboxViolation(
                f"import of {name!r} is not allowed in reward code; only numpy, torch, math and typing "
                "(as allow-listed stand-ins) can be imported."
            )
        if fromlist:
            return modules[name]
        return modules[name.split(".")[0]]

    return guarded_import


def _print(*args: Any, **kwargs: Any) -> None:
    """Prints from reward code go nowhere: the worker has no terminal to write to."""


class _PrintCollector:
    """RestrictedPython routes `print` through `_print_`; reward code output is discarded."""

    def __init__(self, _getattr_: Any = None) -> None:
        pass

    def _call_print(self, *args: Any, **kwargs: Any) -> None:
        return None


def _guarded_getiter(obj: Any) -> Any:
    return iter(obj)


def _apply(f: Any, *args: Any, **kwargs: Any) -> Any:
    return f(*args, **kwargs)


EXTRA_BUILTINS = (
    "sum min max any all enumerate list dict set frozenset map filter reversed iter next len range zip abs "
    "round "
    "float int bool tuple isinstance sorted divmod pow str slice"
).split()


@lru_cache(maxsize=1)
def _modules() -> dict[str, StandIn]:
    # Stand-ins are read-only to restricted code, and each request runs in its own child process.
    return build_modules()


def reward_globals() -> dict[str, Any]:
    """A fresh globals dict for one execution of restricted reward code."""
    modules = _modules()
    safe = dict(safe_builtins)
    for name in EXTRA_BUILTINS:
        safe[name] = getattr(builtins, name)
    for name in ("setattr", "delattr", "hasattr", "getattr", "id", "hash", "type", "vars", "dir", "__build_class__"):
        safe.pop(name, None)
    safe["getattr"] = guarded_getattr
    safe["__import__"] = _make_import(modules)
    return {
        "__builtins__": safe,
        "__name__": "reward",
        "_getattr_": guarded_getattr,
        "_getitem_": lambda obj, key: obj[key],
        "_getiter_": _guarded_getiter,
        "_write_": guarded_write,
        "_inplacevar_": inplace_var,
        "_iter_unpack_sequence_": guarded_iter_unpack_sequence,
        "_unpack_sequence_": guarded_unpack_sequence,
        "_apply_": _apply,
        "_print_": _PrintCollector,
    }


def load_reward(code: str) -> Any:
    """Compile and run reward code's module level in this process; returns its `compute_reward`."""
    compiled, problems = compile_reward(code)
    if compiled is None:
        raise SandboxError("; ".join(_describe(p) for p in problems))
    namespace = reward_globals()
    exec(compiled, namespace)
    fn = namespace.get(REWARD_FUNCTION)
    if not callable(fn):
        raise SandboxError(f"{REWARD_FUNCTION} is not a function after running the module level; define it with def.")
    return fn


def _describe(p: CodeProblem) -> str:
    where = f"line {p.line}: " if p.line else ""
    return f"{where}{p.message}" + (f" ({p.fix})" if p.fix else "")
