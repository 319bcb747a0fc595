"""What one sandboxed child does with a request: run a reward on a batch, or run every validation check.

These functions run inside the limited child process (see crwm.sandbox.worker); they take the
request's JSON meta and arrays and return the reply's meta and arrays. Reward-code failures become
`error` entries in the reply, never exceptions out of the child.
"""

from __future__ import annotations

import ast
import time
import traceback
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from crwm.errors import SandboxError
from crwm.sandbox import prune
from crwm.sandbox.contract import CodeProblem, check_output, inputs_read
from crwm.sandbox.namespace import SandboxViolation
from crwm.sandbox.restricted import FILENAME, compile_reward, reward_globals
from crwm.sandbox.terms import PERTURB, TermSite, instrument, term_sites
from crwm.sandbox.wire import OBS_PREFIX
from crwm.task import REWARD_FUNCTION, call_reward


def execute(meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Dispatch one request; any failure of the reward code becomes a structured error."""
    op = meta.get("op")
    try:
        if op == "run":
            return run_job(meta, arrays)
        if op == "validate":
            return validate_job(meta, arrays), {}
        if op == "ping":
            return {"ok": True}, {}
        return {"ok": False, "error": {"kind": "protocol", "message": f"unknown op {op!r}"}}, {}
    except RewardFailure as e:
        return {"ok": False, "error": e.as_dict()}, {}


class RewardFailure(Exception):
    """A compile, contract or runtime failure of the reward code, with where it happened."""

    def __init__(self, kind: str, message: str, line: int | None = None, col: int | None = None, fix: str = ""):
        super().__init__(message)
        self.kind, self.message, self.line, self.col, self.fix = kind, message, line, col, fix

    def as_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "message": self.message,
            "line": self.line,
            "col": self.col,
            "fix": self.fix,
        }


# Code objects the worker compiled (and cached) before handing the request to this child, by source.
PRECOMPILED: dict[str, Any] = {}


def load(code: str, extra_globals: dict[str, Any] | None = None) -> tuple[Callable[..., Any], bool]:
    """Compile restricted and run the module level; returns compute_reward and whether it uses torch."""
    compiled = PRECOMPILED.pop(code, None)
    problems: list[CodeProblem] = []
    if compiled is None:
        compiled, problems = compile_reward(code)
    if compiled is None:
        p = problems[0]
        raise RewardFailure("compile", "; ".join(q.message for q in problems), p.line, p.col, p.fix)
    namespace = reward_globals() | (extra_globals or {})
    guarded(lambda: exec(compiled, namespace), "running the module level")
    fn = namespace.get(REWARD_FUNCTION)
    if not callable(fn):
        raise RewardFailure("contract", f"{REWARD_FUNCTION} is not a function", fix="Define it with def.")
    return fn, uses_torch(code)


def uses_torch(code: str) -> bool:
    tree = ast.parse(code)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import) and any(a.name.split(".")[0] == "torch" for a in node.names):
            return True
        if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "torch":
            return True
    return False


def guarded(thunk: Callable[[], Any], doing: str) -> Any:
    """Run reward code; turn whatever it raises into a RewardFailure that names the reward's line."""
    try:
        with np.errstate(all="ignore"):
            return thunk()
    except RewardFailure:
        raise
    except SandboxViolation as e:
        raise RewardFailure(
            "violation", str(e), _reward_line(e), fix="Use only allow-listed array functions."
        ) from None
    except SandboxError as e:
        raise RewardFailure("contract", str(e), _reward_line(e)) from None
    except RecursionError:
        raise RewardFailure("runtime", f"recursion too deep while {doing}", fix="Remove the recursion.") from None
    except MemoryError:
        raise RewardFailure("limit", f"out of memory while {doing}", fix="Use less memory per step.") from None
    except Exception as e:  # reward code may raise anything; the reply names it
        raise RewardFailure(
            "runtime",
            f"{type(e).__name__} while {doing}: {e}",
            _reward_line(e),
            fix="Fix the reward code at that line so it runs on batched arrays.",
        ) from None


def _reward_line(e: BaseException) -> int | None:
    line = None
    for frame in traceback.extract_tb(e.__traceback__):
        if frame.filename == FILENAME:
            line = frame.lineno
    return line


def to_inputs(obs: Mapping[str, np.ndarray], torch_inputs: bool) -> dict[str, Any]:
    if not torch_inputs:
        return {k: v.copy() for k, v in obs.items()}
    import torch

    return {k: torch.from_numpy(v.copy()) for k, v in obs.items()}


def call(
    fn: Callable[..., Any], obs: Mapping[str, np.ndarray], torch_inputs: bool
) -> tuple[np.ndarray, dict[str, np.ndarray], list[str]]:
    """One contract call on a batch; returns float64 (batch,) total and components plus warnings."""
    batch = _batch_size(obs)
    out = guarded(lambda: call_reward(fn, to_inputs(obs, torch_inputs)), "calling compute_reward")
    return guarded(lambda: check_output(out, batch), "checking what compute_reward returned")


def _batch_size(obs: Mapping[str, np.ndarray]) -> int:
    sizes = {v.shape[0] if v.ndim else 0 for v in obs.values()}
    if len(sizes) != 1 or 0 in sizes:
        raise RewardFailure("input", f"observations need one shared leading batch dimension; got sizes {sorted(sizes)}")
    return sizes.pop()


def run_job(meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    t0 = time.perf_counter()
    fn, torch_inputs = load(meta["code"])
    load_ms = _ms(t0)
    obs = {k[len(OBS_PREFIX) :]: v for k, v in arrays.items() if k.startswith(OBS_PREFIX)}
    t0 = time.perf_counter()
    total, components, warnings = call(fn, obs, torch_inputs)
    out = {"total": total} | {f"component:{k}": v for k, v in components.items()}
    timings = {"load_ms": load_ms, "call_ms": _ms(t0)}
    return {"ok": True, "components": list(components), "warnings": warnings, "timings": timings}, out


def validate_job(meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    """Contract, NaN/inf, determinism, single step, static proof and perturbation checks in one child."""
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    fn, torch_inputs = load(meta["code"])
    timings["compile_ms"] = _ms(t0)
    obs = {k[len(OBS_PREFIX) :]: v for k, v in arrays.items() if k.startswith(OBS_PREFIX)}

    t0 = time.perf_counter()
    total, components, warnings = call(fn, obs, torch_inputs)
    again, _, _ = call(fn, obs, torch_inputs)
    single_ok, single_error = True, None
    try:
        one, _, _ = call(fn, {k: v[:1] for k, v in obs.items()}, torch_inputs)
        if not np.allclose(one, total[:1], equal_nan=True, rtol=1e-5, atol=1e-8):
            warnings.append(
                "the reward of the first step alone differs from its value inside the batch "
                f"({one[0]:.6g} vs {total[0]:.6g}); the reward mixes steps of a batch."
            )
    except RewardFailure as e:
        single_ok, single_error = False, e.as_dict()
    timings["contract_ms"] = _ms(t0)

    def finite_report(a: np.ndarray) -> dict[str, int]:
        return {"nan": int(np.isnan(a).sum()), "inf": int(np.isinf(a).sum())}

    t0 = time.perf_counter()
    tree = ast.parse(meta["code"])
    targets: dict[str, list[str]] = meta.get("targets", {})
    sites = term_sites(tree)
    term_groups = {
        component: [sites[k] for k in keys if k in sites]
        for component, keys in meta.get("term_targets", {}).items()
        if component not in targets
    }
    located = {c: group for c, group in term_groups.items() if group}
    static = prune.static_dependence(tree, inputs_read(tree), targets, located)
    for component, group in term_groups.items():
        if not group:
            static[component] = prune.StaticResult(
                "unknown", "its returned term is not defined by a top-level assignment"
            )
    timings["static_ms"] = _ms(t0)

    t0 = time.perf_counter()
    dynamic: dict[str, dict[str, Any]] = {}
    grid = prune.scales(int(meta.get("n_perturbations", 32)))
    for i, (component, names) in enumerate(targets.items()):
        present = [n for n in names if n in obs]
        if not present:
            dynamic[component] = {
                "verdict": "not_run",
                "reason": "none of its inputs is an observation of this call",
            }
            continue
        result: dict[str, Any] = {"verdict": "identical", "runs": 0}
        for scale, moved in prune.perturbed(obs, present, grid, seed=1000 + i):
            result["runs"] += 1
            try:
                moved_total, _, _ = call(fn, moved, torch_inputs)
            except RewardFailure as e:
                result.update(verdict="changed", scale=scale, reason=f"the reward failed: {e.message}")
                break
            if not prune.identical(moved_total, total):
                diff = np.abs(np.nan_to_num(moved_total - total, nan=np.inf))
                result.update(verdict="changed", scale=scale, max_abs_diff=float(diff.max()))
                break
        dynamic[component] = result
    dynamic |= _perturb_terms(meta["code"], tree, located, obs, torch_inputs, grid)
    for component, group in term_groups.items():
        if not group:
            dynamic[component] = {"verdict": "not_run", "reason": "the term could not be located in the code"}
    timings["dynamic_ms"] = _ms(t0)

    return {
        "ok": True,
        "torch_inputs": torch_inputs,
        "components": {k: finite_report(v) for k, v in components.items()},
        "total": finite_report(total),
        "deterministic": prune.identical(total, again),
        "single_step_ok": single_ok,
        "single_step_error": single_error,
        "warnings": warnings,
        "static": {k: {"verdict": v.verdict, "reason": v.reason, "lines": v.lines} for k, v in static.items()},
        "dynamic": dynamic,
        "timings": timings,
    }


def _perturb_terms(
    code: str,
    tree: ast.Module,
    groups: dict[str, list[TermSite]],
    obs: Mapping[str, np.ndarray],
    torch_inputs: bool,
    grid: np.ndarray,
) -> dict[str, dict[str, Any]]:
    """Add noise to each returned term where it is defined; the total must stay bit-identical."""
    if not groups:
        return {}
    state: dict[str, Any] = {"key": None, "scale": 0.0, "rng": np.random.default_rng(0)}

    def perturb(value: Any, key: str) -> Any:
        if key != state["key"]:
            return value
        shape = tuple(getattr(value, "shape", ()))
        noise = state["scale"] * state["rng"].standard_normal(shape)
        if hasattr(value, "detach"):
            import torch

            return value + torch.from_numpy(noise).to(value.dtype)
        return np.asarray(value, dtype=np.float64) + noise

    instrumented = instrument(tree, [site for group in groups.values() for site in group])
    fn, _ = load(instrumented, {PERTURB: perturb})
    base, _, _ = call(fn, obs, torch_inputs)
    out: dict[str, dict[str, Any]] = {}
    for i, (component, group) in enumerate(groups.items()):
        result: dict[str, Any] = {"verdict": "identical", "runs": 0, "terms": [s.key for s in group]}
        state["rng"] = np.random.default_rng(2000 + i)
        for scale in grid:
            state["scale"] = float(scale)
            for site in group:
                state["key"] = site.key
                result["runs"] += 1
                try:
                    moved, _, _ = call(fn, obs, torch_inputs)
                except RewardFailure as e:
                    result.update(verdict="changed", scale=float(scale), reason=f"the reward failed: {e.message}")
                    break
                if not prune.identical(moved, base):
                    result.update(verdict="changed", scale=float(scale))
                    break
            state["key"] = None
            if result["verdict"] == "changed":
                break
        out[component] = result
    return out


def _ms(t0: float) -> float:
    return round((time.perf_counter() - t0) * 1000, 3)
