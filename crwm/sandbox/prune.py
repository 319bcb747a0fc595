"""Zero-coefficient proof for spurious inputs: sympy data-flow from the returned total, and perturbation.

Static: the symbolic walk (crwm.sandbox.symbolic) gives the total as an expression; the component
is independent when none of its inputs (or its returned term's opaque symbol) is left in it. An
input the code never reads is independent whatever the control flow.

Dynamic: perturb only the spurious inputs over scales 1e-3 ... 1e4 and require a bit-identical
total; thresholds such as `(|v| > 5).float()` have zero gradient, which is why this is not autograd.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import sympy as sp

from crwm.sandbox.contract import InputsRead
from crwm.sandbox.symbolic import SymbolicWalk, Unproven
from crwm.sandbox.terms import TermSite

StaticVerdict = Literal["independent", "depends", "unknown"]


@dataclass
class StaticResult:
    verdict: StaticVerdict
    reason: str = ""
    lines: list[int] = field(default_factory=list)


def static_dependence(
    tree: ast.Module,
    inputs: InputsRead,
    targets: Mapping[str, list[str]],
    terms: Mapping[str, list[TermSite]] | None = None,
) -> dict[str, StaticResult]:
    """Per component: does the returned total depend on any of its input names, or its returned terms?"""
    out: dict[str, StaticResult] = {}
    pending: dict[str, list[str]] = {}
    sites = [site for group in (terms or {}).values() for site in group]
    for component, group in (terms or {}).items():
        pending[component] = [site.symbol() for site in group]
    for component, names in targets.items():
        read = [n for n in names if inputs.lines.get(n)]
        if not read and not inputs.dynamic_keys:
            out[component] = StaticResult("independent", "the code never reads " + ", ".join(names))
        else:
            pending[component] = names
    if not pending:
        return out
    try:
        walk = SymbolicWalk(tree, inputs.takes_dict, sites)
        free = {str(s) for s in walk.inputs_of(_expression(walk.run()))}
    except Unproven as e:
        at = f" (line {e.line})" if e.line else ""
        for component in pending:
            out[component] = StaticResult("unknown", f"static walk stopped: {e.reason}{at}", [e.line] if e.line else [])
        return out
    except (RecursionError, MemoryError, ValueError, TypeError, AttributeError) as e:
        for component in pending:
            out[component] = StaticResult("unknown", f"static walk failed ({type(e).__name__})")
        return out
    for component, names in pending.items():
        hit = [n for n in names if n in free]
        if hit:
            lines = sorted({ln for n in hit for ln in inputs.lines.get(n, [])})
            lines += [s.at[0] for s in sites if s.symbol() in hit]
            out[component] = StaticResult("depends", f"the total is a function of {', '.join(hit)}", lines)
        else:
            out[component] = StaticResult("independent", "the coefficient of " + ", ".join(names) + " folds to zero")
    return out


def _expression(total: Any) -> sp.Basic:
    if isinstance(total, sp.Basic):
        return total
    raise Unproven("the returned total is not an expression the walk can see")


def perturbed(
    obs: Mapping[str, np.ndarray], names: list[str], scales: np.ndarray, seed: int = 0
) -> Iterator[tuple[float, dict[str, np.ndarray]]]:
    """Copies of `obs` in which only `names` move, by `scale * N(0, 1)` noise, one copy per scale."""
    rng = np.random.default_rng(seed)
    for scale in scales:
        moved = dict(obs)
        for n in names:
            moved[n] = obs[n] + float(scale) * rng.standard_normal(obs[n].shape)
        yield float(scale), moved


def scales(n: int = 32, low: float = 1e-3, high: float = 1e4) -> np.ndarray:
    return np.logspace(np.log10(low), np.log10(high), n)


def identical(a: np.ndarray, b: np.ndarray) -> bool:
    """Bit-for-bit equal totals, NaN where NaN was."""
    return a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=True))
