"""Straight-line symbolic execution of reward code with sympy: the total as an expression in the inputs.

Each observation is a sympy symbol and every array function an uninterpreted application, so
`0.0 * exp(-d)` folds to 0 and the inputs the total can depend on are what is left in it. Branches,
loops, calls it cannot inline, computed indexes and in-place updates of shared arrays raise
`Unproven`: the proof fails closed.
"""

from __future__ import annotations

import ast
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import sympy as sp

from crwm.sandbox.terms import TermSite, node_span

MAX_INLINE_DEPTH = 8
# Functions whose result depends on their array argument's shape, dtype or device only.
SHAPE_ONLY = frozenset(
    "zeros_like ones_like empty_like full_like new_zeros new_ones shape size dim ndim device dtype numel len".split()
)
SHAPE = sp.Symbol("shape:")  # stands for an array's shape, dtype or device: never an input
BUILTINS = frozenset("abs min max sum float int bool len round pow range tuple list".split())


class Unproven(Exception):
    """The static walk cannot follow this construct; the proof fails closed."""

    def __init__(self, reason: str, node: ast.AST | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.line = getattr(node, "lineno", None)


@dataclass(frozen=True)
class _Module:
    name: str


@dataclass(frozen=True)
class _Callable:
    name: str
    receiver: Any = None


class _ObsDict:
    pass


_OBS = _ObsDict()


def _sym(value: Any, node: ast.AST | None = None) -> sp.Basic:
    """A value as a sympy argument of an uninterpreted function."""
    if isinstance(value, sp.Basic):
        return value
    if isinstance(value, (list, tuple)):
        return sp.Tuple(*(_sym(v, node) for v in value))
    if isinstance(value, _Module):
        return sp.Symbol(f"module:{value.name}")
    if isinstance(value, _Callable) and value.receiver is None:
        return sp.Symbol(f"fn:{value.name}")
    raise Unproven(f"cannot follow a {type(value).__name__} value symbolically", node)


def _const(value: Any, node: ast.AST) -> Any:
    if isinstance(value, bool):
        return sp.Integer(int(value))
    if isinstance(value, int):
        return sp.Integer(value)
    if isinstance(value, float):
        return sp.Float(value)
    if isinstance(value, str):
        return sp.Symbol(f"str:{value}")
    if value is None or value is Ellipsis:
        return sp.Symbol(f"const:{value}")
    raise Unproven(f"constant {value!r} is not supported", node)


_BINOPS: dict[type, Callable[[Any, Any], Any]] = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
    ast.Pow: lambda a, b: a**b,
}


class SymbolicWalk:
    """Symbolic execution of straight-line reward code."""

    def __init__(self, tree: ast.Module, takes_dict: bool, terms: list[TermSite] | None = None) -> None:
        self.takes_dict = takes_dict
        # Returned terms under test stand for themselves: an opaque symbol where they are defined.
        self.opaque_bindings = {t.at: t for t in terms or [] if t.kind == "binding"}
        self.opaque_values = {t.at: t.symbol() for t in terms or [] if t.kind == "value"}
        self.globals: dict[str, Any] = {}
        self.helpers: dict[str, ast.FunctionDef] = {}
        self._applied: dict[tuple[str, tuple[sp.Basic, ...]], sp.Symbol] = {}
        self._inputs: dict[sp.Basic, frozenset[sp.Symbol]] = {}
        for node in tree.body:
            self._module_statement(node)

    def _app(self, name: str, *args: sp.Basic) -> sp.Symbol:
        """An uninterpreted function application, as an opaque symbol that remembers its inputs.

        Equal applications are one symbol, so `f(x) - f(x)` still folds to 0; an opaque symbol
        keeps sympy's assumption machinery out of the walk (a sympy Function was ~10x slower).
        """
        key = (name, args)
        symbol = self._applied.get(key)
        if symbol is None:
            symbol = sp.Symbol(f"app:{len(self._applied)}:{name}")
            self._applied[key] = symbol
            self._inputs[symbol] = frozenset().union(*(self.inputs_of(a) for a in args))
        return symbol

    def inputs_of(self, expr: sp.Basic) -> frozenset[sp.Symbol]:
        """The symbols of `expr` with every opaque application replaced by what it depends on."""
        out: set[sp.Symbol] = set()
        for s in expr.free_symbols:
            out |= self._inputs.get(s, {s})
        return frozenset(out)

    def _module_statement(self, node: ast.stmt) -> None:
        if isinstance(node, ast.FunctionDef):
            self.helpers[node.name] = node
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            self._bind_import(node, self.globals)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)) and node.value is not None:
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            try:
                value = self.expr(node.value, self.globals, 0)
            except Unproven:
                value = None  # unusable at module level; using it later fails closed
            for t in targets:
                if isinstance(t, ast.Name):
                    self.globals[t.id] = value if value is not None else _Unusable(t.id)

    @staticmethod
    def _bind_import(node: ast.Import | ast.ImportFrom, env: dict[str, Any]) -> None:
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.asname:
                    env[a.asname] = _Module(a.name)
                else:
                    env[a.name.split(".")[0]] = _Module(a.name.split(".")[0])
        else:
            for a in node.names:
                env[a.asname or a.name] = _Callable(f"{node.module}.{a.name}")

    def run(self) -> Any:
        """The symbolic total returned by compute_reward."""
        fn = self.helpers["compute_reward"]
        env: dict[str, Any] = {}
        for a in (*fn.args.posonlyargs, *fn.args.args, *fn.args.kwonlyargs):
            env[a.arg] = _OBS if self.takes_dict else sp.Symbol(a.arg)
        out = self.body(fn.body, env, 0)
        if not (isinstance(out, (tuple, list)) and len(out) == 2):
            raise Unproven("compute_reward does not return a (total, components) pair the walk can see", fn)
        return out[0]

    def body(self, stmts: list[ast.stmt], env: dict[str, Any], depth: int) -> Any:
        aliases: dict[str, set[str]] = {}
        for i, node in enumerate(stmts):
            if isinstance(node, ast.Return):
                if i != len(stmts) - 1 or node.value is None:
                    raise Unproven("a return before the end of the function", node)
                return self.expr(node.value, env, depth)
            self.statement(node, env, aliases, depth)
        raise Unproven("the function does not end with a return statement", stmts[-1] if stmts else None)

    def statement(self, node: ast.stmt, env: dict[str, Any], aliases: dict[str, set[str]], depth: int) -> None:
        if isinstance(node, (ast.Pass, ast.Assert)):
            return
        if isinstance(node, ast.Expr):
            if isinstance(node.value, ast.Constant):
                return
            if isinstance(node.value, ast.Call):
                self._effect_call(node.value, env, aliases, depth)
                return
            raise Unproven("an expression statement with unknown effects", node)
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            self._bind_import(node, env)
            return
        if isinstance(node, ast.With):
            for stmt in node.body:
                self.statement(stmt, env, aliases, depth)
            return
        if isinstance(node, ast.AnnAssign):
            if node.value is None:
                return
            node = ast.copy_location(ast.Assign(targets=[node.target], value=node.value), node)
        if isinstance(node, ast.Assign):
            value = self.expr(node.value, env, depth)
            for target in node.targets:
                self.assign(target, value, node.value, env, aliases, depth)
            self._opaque_binding(node, env)
            return
        if isinstance(node, ast.AugAssign):
            op = _BINOPS.get(type(node.op))
            if op is None:
                raise Unproven(f"augmented operator {type(node.op).__name__}", node)
            load = ast.copy_location(_as_load(node.target), node)
            value = self._binop(op, self.expr(load, env, depth), self.expr(node.value, env, depth), node)
            if isinstance(node.target, ast.Name):
                # numpy/torch `x += v` updates x in place: every name sharing x sees it.
                self._check_unshared(node.target.id, aliases, node)
            self.assign(node.target, value, None, env, aliases, depth)
            self._opaque_binding(node, env)
            return
        kind = type(node).__name__
        raise Unproven(f"{kind} statement (branches, loops and nested definitions are not followed)", node)

    def assign(
        self,
        target: ast.expr,
        value: Any,
        source: ast.expr | None,
        env: dict[str, Any],
        aliases: dict[str, set[str]],
        depth: int,
    ) -> None:
        if isinstance(target, ast.Name):
            env[target.id] = value
            aliases.pop(target.id, None)
            for group in aliases.values():
                group.discard(target.id)
            if source is not None:
                for other in _shared_names(source):
                    if other != target.id:
                        aliases.setdefault(target.id, set()).add(other)
                        aliases.setdefault(other, set()).add(target.id)
            return
        if isinstance(target, (ast.Tuple, ast.List)):
            if not isinstance(value, (tuple, list)) or len(value) != len(target.elts):
                raise Unproven("tuple unpacking of a value the walk cannot split", target)
            for t, v in zip(target.elts, value, strict=True):
                self.assign(t, v, None, env, aliases, depth)
            return
        if isinstance(target, ast.Subscript) and isinstance(target.value, ast.Name):
            name = target.value.id
            holder = env.get(name)
            if isinstance(holder, dict):
                key = self._constant_key(target.slice, env, depth)
                holder[key] = value
                return
            if isinstance(holder, sp.Basic):
                self._check_unshared(name, aliases, target)
                index = self._index(target.slice, env, depth)
                env[name] = self._app("setitem", holder, index, _sym(value, target))
                return
        raise Unproven("assignment to a target the walk cannot follow", target)

    @staticmethod
    def _check_unshared(name: str, aliases: dict[str, set[str]], node: ast.AST) -> None:
        if aliases.get(name):
            raise Unproven(f"in-place update of {name!r}, which may share memory with {sorted(aliases[name])}", node)

    def _effect_call(self, call: ast.Call, env: dict[str, Any], aliases: dict[str, set[str]], depth: int) -> None:
        func = call.func
        if isinstance(func, ast.Attribute) and isinstance(func.value, ast.Name):
            name = func.value.id
            holder = env.get(name)
            if isinstance(holder, dict) and func.attr == "update" and len(call.args) == 1 and not call.keywords:
                other = self.expr(call.args[0], env, depth)
                if isinstance(other, dict):
                    holder.update(other)
                    return
            if isinstance(holder, list) and func.attr == "append" and len(call.args) == 1:
                holder.append(self.expr(call.args[0], env, depth))
                return
            if isinstance(holder, sp.Basic) and func.attr.endswith("_"):
                self._check_unshared(name, aliases, call)
                env[name] = self.expr(call, env, depth)
                return
        raise Unproven("a call whose side effects the walk cannot follow", call)

    def _constant_key(self, node: ast.expr, env: dict[str, Any], depth: int) -> Any:
        if isinstance(node, ast.Constant) and isinstance(node.value, (str, int)):
            return node.value
        raise Unproven("a computed dictionary key", node)

    def _index(self, node: ast.expr, env: dict[str, Any], depth: int) -> sp.Basic:
        """A subscript index that is a constant, a constant slice or a tuple of those."""
        if _constant_index(node):
            return sp.Symbol(f"index:{ast.unparse(node)}")
        raise Unproven(f"computed index [{ast.unparse(node)}]", node)

    def _opaque_binding(self, node: ast.stmt, env: dict[str, Any]) -> None:
        site = self.opaque_bindings.get(node_span(node))
        if site is not None and site.name is not None:
            env[site.name] = sp.Symbol(site.symbol())

    def expr(self, node: ast.expr, env: dict[str, Any], depth: int) -> Any:
        if self.opaque_values and node_span(node) in self.opaque_values:
            return sp.Symbol(self.opaque_values[node_span(node)])
        if isinstance(node, ast.Constant):
            return _const(node.value, node)
        if isinstance(node, ast.Name):
            return self._lookup(node, env)
        if isinstance(node, ast.BinOp):
            left, right = self.expr(node.left, env, depth), self.expr(node.right, env, depth)
            op = _BINOPS.get(type(node.op))
            if op is not None:
                return self._binop(op, left, right, node)
            return self._app(type(node.op).__name__.lower(), _sym(left, node), _sym(right, node))
        if isinstance(node, ast.UnaryOp):
            operand = self.expr(node.operand, env, depth)
            if isinstance(node.op, ast.USub):
                return -_sym(operand, node)
            if isinstance(node.op, ast.UAdd):
                return operand
            return self._app(type(node.op).__name__.lower(), _sym(operand, node))
        if isinstance(node, ast.Compare):
            args = [self.expr(node.left, env, depth), *(self.expr(c, env, depth) for c in node.comparators)]
            ops = "_".join(type(o).__name__.lower() for o in node.ops)
            return self._app(f"compare_{ops}", *(_sym(a, node) for a in args))
        if isinstance(node, ast.BoolOp):
            name = type(node.op).__name__.lower()
            return self._app(f"bool_{name}", *(_sym(self.expr(v, env, depth), node) for v in node.values))
        if isinstance(node, ast.IfExp):
            parts = (node.test, node.body, node.orelse)
            return self._app("ifexp", *(_sym(self.expr(p, env, depth), node) for p in parts))
        if isinstance(node, (ast.Tuple, ast.List)):
            if any(isinstance(e, ast.Starred) for e in node.elts):
                raise Unproven("starred element", node)
            return tuple(self.expr(e, env, depth) for e in node.elts)
        if isinstance(node, ast.Dict):
            if any(k is None for k in node.keys):
                raise Unproven("dictionary unpacking", node)
            return {
                self._constant_key(k, env, depth): self.expr(v, env, depth)  # type: ignore[arg-type]
                for k, v in zip(node.keys, node.values, strict=True)
            }
        if isinstance(node, ast.Subscript):
            return self._subscript(node, env, depth)
        if isinstance(node, ast.Attribute):
            return self._attribute(node, env, depth)
        if isinstance(node, ast.Call):
            return self._call(node, env, depth)
        raise Unproven(
            f"{type(node).__name__} expression (comprehensions, lambdas and the like are not followed)", node
        )

    @staticmethod
    def _binop(op: Callable[[Any, Any], Any], left: Any, right: Any, node: ast.AST) -> Any:
        try:
            return op(_sym(left, node), _sym(right, node))
        except (TypeError, ValueError, ZeroDivisionError, ArithmeticError) as e:
            raise Unproven(f"arithmetic the walk cannot represent ({e})", node) from None

    def _lookup(self, node: ast.Name, env: dict[str, Any]) -> Any:
        if node.id in env:
            return env[node.id]
        if node.id in self.globals:
            value = self.globals[node.id]
            if isinstance(value, _Unusable):
                raise Unproven(f"module-level name {node.id!r} is not a value the walk can follow", node)
            return value
        if node.id in self.helpers:
            return _Callable(f"helper:{node.id}")
        if node.id in BUILTINS:
            return _Callable(node.id)
        raise Unproven(f"name {node.id!r} is not defined where the walk can see it", node)

    def _subscript(self, node: ast.Subscript, env: dict[str, Any], depth: int) -> Any:
        base = self.expr(node.value, env, depth)
        if base is _OBS:
            key = obs_key_of(node)
            if key is None:
                raise Unproven("obs[...] with a computed key", node)
            return sp.Symbol(key)
        if isinstance(base, dict):
            key = self._constant_key(node.slice, env, depth)
            if key not in base:
                raise Unproven(f"key {key!r} is not in the dictionary", node)
            return base[key]
        if isinstance(base, (tuple, list)):
            if isinstance(node.slice, ast.Constant) and isinstance(node.slice.value, int):
                try:
                    return base[node.slice.value]
                except IndexError:
                    raise Unproven("index out of range", node) from None
            raise Unproven("computed index into a sequence", node)
        return self._app("getitem", _sym(base, node), self._index(node.slice, env, depth))

    def _attribute(self, node: ast.Attribute, env: dict[str, Any], depth: int) -> Any:
        base = self.expr(node.value, env, depth)
        if isinstance(base, _Module):
            return _Module(f"{base.name}.{node.attr}")
        if base is _OBS:
            raise Unproven("obs used other than obs[key] or obs.get(key)", node)
        if node.attr in SHAPE_ONLY:
            return self._app(f"attr_{node.attr}", SHAPE)
        if node.attr in ("T", "real", "imag", "mT"):
            return self._app(f"attr_{node.attr}", _sym(base, node))
        return _Callable(node.attr, receiver=base)

    def _call(self, node: ast.Call, env: dict[str, Any], depth: int) -> Any:
        if isinstance(node.func, ast.Attribute) and isinstance(node.func.value, ast.Name):
            holder = env.get(node.func.value.id)
            if holder is _OBS and node.func.attr == "get":
                key = obs_key_of(node.func.value, node)
                if key is None:
                    raise Unproven("obs.get with a computed key", node)
                return sp.Symbol(key)
            if isinstance(holder, dict) and node.func.attr == "values" and not node.args:
                return tuple(holder.values())
        func = self.expr(node.func, env, depth)
        if any(isinstance(a, ast.Starred) for a in node.args) or any(k.arg is None for k in node.keywords):
            raise Unproven("a call with *args or **kwargs", node)
        args = [self.expr(a, env, depth) for a in node.args]
        kwargs = {k.arg: self.expr(k.value, env, depth) for k in node.keywords if k.arg is not None}
        if isinstance(func, _Module):
            func = _Callable(func.name)
        if not isinstance(func, _Callable):
            raise Unproven("a call of a value that is not a known function", node)
        short = func.name.rsplit(".", 1)[-1]
        if func.name.startswith("helper:"):
            return self._inline(func.name[7:], args, kwargs, node, depth)
        if func.receiver is None and func.name == "sum" and len(args) == 1 and isinstance(args[0], (tuple, list)):
            return sp.Add(*(_sym(a, node) for a in args[0]))
        if func.receiver is None and func.name in ("float", "abs") and len(args) == 1 and not kwargs:
            return self._app(func.name, _sym(args[0], node))
        if short in SHAPE_ONLY:
            args = [SHAPE] + args[1:] if func.receiver is None else args
            if func.receiver is not None:
                return self._app(f"method_{short}", SHAPE, *(_sym(a, node) for a in args))
        sym_args = [_sym(a, node) for a in args]
        sym_kwargs = [sp.Tuple(sp.Symbol(f"kw:{k}"), _sym(v, node)) for k, v in sorted(kwargs.items())]
        if func.receiver is not None:
            return self._app(f"method_{func.name}", _sym(func.receiver, node), *sym_args, *sym_kwargs)
        return self._app(func.name, *sym_args, *sym_kwargs)

    def _inline(self, name: str, args: list[Any], kwargs: dict[str, Any], node: ast.AST, depth: int) -> Any:
        if depth >= MAX_INLINE_DEPTH:
            raise Unproven(f"helper {name!r} nests deeper than {MAX_INLINE_DEPTH} calls", node)
        fn = self.helpers[name]
        a = fn.args
        if a.vararg or a.kwarg or a.posonlyargs:
            raise Unproven(f"helper {name!r} takes *args, **kwargs or positional-only arguments", node)
        params = [p.arg for p in (*a.args, *a.kwonlyargs)]
        env: dict[str, Any] = {}
        defaults = dict(zip([p.arg for p in a.args][len(a.args) - len(a.defaults) :], a.defaults, strict=True))
        defaults.update({p.arg: d for p, d in zip(a.kwonlyargs, a.kw_defaults, strict=True) if d is not None})
        for p, v in zip(params, args, strict=False):
            env[p] = v
        for k, v in kwargs.items():
            if k not in params:
                raise Unproven(f"helper {name!r} has no parameter {k!r}", node)
            env[k] = v
        for p in params:
            if p not in env:
                if p not in defaults:
                    raise Unproven(f"helper {name!r} is called without {p!r}", node)
                env[p] = self.expr(defaults[p], {}, depth + 1)
        if len(args) > len(a.args):
            raise Unproven(f"helper {name!r} is called with too many arguments", node)
        return self.body(fn.body, env, depth + 1)


@dataclass(frozen=True)
class _Unusable:
    name: str


def _as_load(target: ast.expr) -> ast.expr:
    clone = ast.parse(ast.unparse(target), mode="eval").body
    return clone


def _shared_names(node: ast.expr) -> set[str]:
    """Names whose array the value of `node` may share memory with (a view or the same object)."""
    if isinstance(node, ast.Name):
        return {node.id}
    if isinstance(node, (ast.Subscript, ast.Attribute)):
        return _shared_names(node.value)
    if isinstance(node, ast.Call):
        out: set[str] = set()
        if isinstance(node.func, ast.Attribute):
            out |= _shared_names(node.func.value)
        for a in node.args[:1]:
            out |= _shared_names(a)
        return out
    return set()


def _constant_index(node: ast.expr) -> bool:
    if isinstance(node, ast.Constant):
        return isinstance(node.value, (int, type(None), type(Ellipsis)))
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        return _constant_index(node.operand)
    if isinstance(node, ast.Slice):
        return all(p is None or _constant_index(p) for p in (node.lower, node.upper, node.step))
    if isinstance(node, ast.Tuple):
        return all(_constant_index(e) for e in node.elts)
    return False


def obs_key_of(node: ast.AST, call: ast.AST | None = None) -> str | None:
    """The constant key of an `obs[...]` subscript (node) or an `obs.get(...)` call (name node + call)."""
    if isinstance(node, ast.Subscript):
        s = node.slice
        return s.value if isinstance(s, ast.Constant) and isinstance(s.value, str) else None
    if isinstance(call, ast.Call) and call.args and isinstance(call.args[0], ast.Constant):
        value = call.args[0].value
        return value if isinstance(value, str) else None
    return None
