"""Returned reward terms: where each one is defined, and a copy of the code that can perturb it there.

A spurious component often has no observation of its own (`hand_object_distance` is computed from
two positions), but the components dict names it. Its term is then checked like an input: the
static walk treats the term's definition as an opaque symbol, and the dynamic check adds noise to
the term where it is defined and requires the total to stay bit-identical.
"""

from __future__ import annotations

import ast
import copy
from dataclasses import dataclass
from typing import Literal

from crwm.sandbox.contract import reward_function

PERTURB = "perturb_term__crwm"  # a plain name, so RestrictedPython accepts the instrumented code


@dataclass(frozen=True)
class TermSite:
    """Where the value returned under `key` is defined.

    kind "binding": the last top-level assignment of the local `name` that the dict entry refers to;
    kind "value": the dict entry's own expression. `at` is (line, col, end_line, end_col) of that node.
    """

    key: str
    kind: Literal["binding", "value"]
    at: tuple[int, int, int, int]
    name: str | None = None

    def symbol(self) -> str:
        return f"term:{self.key}"


def node_span(node: ast.AST) -> tuple[int, int, int, int]:
    return (node.lineno, node.col_offset, node.end_lineno or 0, node.end_col_offset or 0)  # type: ignore[attr-defined]


def term_sites(tree: ast.Module) -> dict[str, TermSite]:
    """The returned components dict's constant keys and where their values are defined."""
    body = reward_function(tree).body
    ret = body[-1] if body and isinstance(body[-1], ast.Return) else None
    if ret is None or not isinstance(ret.value, ast.Tuple) or len(ret.value.elts) != 2:
        return {}
    comps = ret.value.elts[1]
    entries: dict[str, ast.expr] = {}
    if isinstance(comps, ast.Dict):
        entries = _constant_entries(comps)
    elif isinstance(comps, ast.Name):
        for stmt in body[:-1]:
            if isinstance(stmt, ast.Assign) and len(stmt.targets) == 1:
                target = stmt.targets[0]
                if isinstance(target, ast.Name) and target.id == comps.id:
                    entries = _constant_entries(stmt.value) if isinstance(stmt.value, ast.Dict) else {}
                elif (
                    isinstance(target, ast.Subscript)
                    and isinstance(target.value, ast.Name)
                    and target.value.id == comps.id
                    and isinstance(target.slice, ast.Constant)
                    and isinstance(target.slice.value, str)
                ):
                    entries[target.slice.value] = stmt.value
    sites: dict[str, TermSite] = {}
    for key, value in entries.items():
        if isinstance(value, ast.Name):
            binding = _last_binding(body[:-1], value.id)
            if binding is not None:
                sites[key] = TermSite(key, "binding", node_span(binding), value.id)
        else:
            sites[key] = TermSite(key, "value", node_span(value))
    return sites


def _constant_entries(node: ast.Dict) -> dict[str, ast.expr]:
    return {
        k.value: v
        for k, v in zip(node.keys, node.values, strict=True)
        if isinstance(k, ast.Constant) and isinstance(k.value, str)
    }


def _last_binding(stmts: list[ast.stmt], name: str) -> ast.stmt | None:
    last = None
    for stmt in stmts:
        targets: list[ast.expr] = []
        if isinstance(stmt, ast.Assign):
            targets = stmt.targets
        elif isinstance(stmt, (ast.AugAssign, ast.AnnAssign)) and getattr(stmt, "value", None) is not None:
            targets = [stmt.target]
        if any(isinstance(t, ast.Name) and t.id == name for t in targets):
            last = stmt
    return last


class _WrapValues(ast.NodeTransformer):
    def __init__(self, sites: dict[tuple[int, int, int, int], str]) -> None:
        self.sites = sites

    def visit(self, node: ast.AST) -> ast.AST:
        if isinstance(node, ast.expr) and hasattr(node, "lineno") and node_span(node) in self.sites:
            return _perturb_call(node, self.sites.pop(node_span(node)))
        return super().visit(node)


def _perturb_call(value: ast.expr, key: str) -> ast.Call:
    return ast.Call(func=ast.Name(id=PERTURB, ctx=ast.Load()), args=[value, ast.Constant(key)], keywords=[])


def instrument(tree: ast.Module, sites: list[TermSite]) -> str:
    """Source of the module with `perturb_term__crwm(value, key)` around every site."""
    tree = copy.deepcopy(tree)
    fn = reward_function(tree)
    values = {s.at: s.key for s in sites if s.kind == "value"}
    bindings = {s.at: s for s in sites if s.kind == "binding"}
    body: list[ast.stmt] = []
    for original in fn.body:
        stmt = _WrapValues(values).visit(original)
        assert isinstance(stmt, ast.stmt)
        body.append(stmt)
        site = bindings.get(node_span(stmt))
        if site is not None and site.name is not None:
            call = _perturb_call(ast.Name(id=site.name, ctx=ast.Load()), site.key)
            body.append(ast.Assign(targets=[ast.Name(id=site.name, ctx=ast.Store())], value=call))
    fn.body = body
    return ast.unparse(ast.fix_missing_locations(tree))
