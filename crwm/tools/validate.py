"""The `validate_reward_code` tool: contract checks and zero-coefficient verdicts for spurious components.

Everything that runs reward code, and the symbolic proof over it, happens inside the sandbox
worker; this module parses, plans the checks (sample inputs, which inputs carry which spurious
component) and turns the worker's reply into a `ValidationReport`.
"""

from __future__ import annotations

import ast
import time
from collections.abc import Mapping
from functools import lru_cache
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, Field

from crwm.errors import CRWMError, InputError
from crwm.normalize import normalize_name as _normalize_uncached
from crwm.pool import Pool, load_pool
from crwm.sandbox import Sandbox, default_sandbox, extract_reward_code
from crwm.sandbox.contract import inputs_read, parse_reward, sample_inputs, sample_shapes
from crwm.sandbox.host import describe_error, observation_arrays
from crwm.sandbox.terms import term_sites
from crwm.task import TaskSpec, get_task, parse_observation_space

Verdict = Literal["pruned", "present", "unknown"]


class CodeIssue(BaseModel):
    """One problem with the reward code: what, where, and how to fix it."""

    kind: str
    message: str
    line: int | None = None
    col: int | None = None
    fix: str = ""


class ComponentVerdict(BaseModel):
    """Whether a spurious component's coefficient is provably zero in the returned total."""

    component: str = Field(description="The spurious name as given.")
    pool_component: str | None = Field(description="Its pool component, if it maps onto one.")
    verdict: Verdict
    inputs: list[str] = Field(description="Observation names that carry this component.")
    terms: list[str] = Field(default_factory=list, description="Returned component keys that name it.")
    static: str = Field(description="independent | depends | unknown, from the symbolic data-flow proof.")
    dynamic: str = Field(description="identical | changed | not_run, from perturbing only its inputs.")
    lines: list[int] = Field(default_factory=list, description="Lines that bring it into the total.")
    why: str


class Finite(BaseModel):
    nan: int = 0
    inf: int = 0


class ValidationReport(BaseModel):
    """Everything `validate_reward_code` found out about one reward function."""

    ok: bool = Field(description="The code compiles, follows the reward contract and runs on batches.")
    errors: list[CodeIssue] = Field(default_factory=list)
    warnings: list[str] = Field(default_factory=list)
    extracted: bool = Field(default=False, description="The code was taken out of a fenced block in the text given.")
    takes_obs_dict: bool | None = None
    inputs_used: list[str] = Field(default_factory=list)
    inputs_unknown: list[str] = Field(
        default_factory=list, description="Inputs the code reads that the observation space does not have."
    )
    input_shapes: dict[str, list[int]] = Field(default_factory=dict)
    components_returned: list[str] = Field(default_factory=list)
    verdicts: list[ComponentVerdict] = Field(default_factory=list)
    nonfinite: dict[str, Finite] = Field(default_factory=dict, description="Terms with NaN/inf on the samples.")
    deterministic: bool | None = None
    single_step_ok: bool | None = None
    torch_inputs: bool | None = None
    timings_ms: dict[str, float] = Field(
        default_factory=dict,
        description="total (this call), worker (round trip to the sandbox), child (inside it), and its phases: "
        "setup, compile, contract, static, dynamic.",
    )
    isolation: str = Field(default="", description='"bwrap+rlimits", or "rlimits" when bubblewrap is unavailable.')
    isolation_note: str = Field(default="", description="Why bubblewrap is not used, when it is not.")

    @property
    def all_pruned(self) -> bool:
        return all(v.verdict == "pruned" for v in self.verdicts)


def validate_reward_code(
    code: str,
    spurious: list[str] | None = None,
    observation_space: Mapping[str, Any] | None = None,
    sample_inputs: Mapping[str, Any] | None = None,
    *,
    task: str | TaskSpec | None = None,
    sandbox: Sandbox | None = None,
    n_perturbations: int = 32,
    batch: int = 8,
    timeout_s: float = 10.0,
) -> ValidationReport:
    """Validate reward code and prove (or refute) that each spurious component is pruned from the total.

    code: the reward module (or an LLM reply containing it in a fenced block).
    spurious: component names whose coefficient must be zero (pool names, aliases or observation keys).
    observation_space: {name: per-step shape}; without it shapes come from the pool by parameter name.
    sample_inputs: {name: array (batch, ...)} to check on instead of random samples.
    task: a registered task id or TaskSpec; gives the observation space and component sources.
    """
    started = time.perf_counter()
    if not isinstance(code, str):
        raise InputError(f"code must be a string of Python source; got {type(code).__name__}.")
    if n_perturbations < 1 or batch < 1:
        raise InputError("n_perturbations and batch must be positive integers.")
    spec = get_task(task) if isinstance(task, str) else task
    space = parse_observation_space(observation_space) if observation_space is not None else None
    if space is None and spec is not None:
        space = dict(spec.observation_space)
    report = ValidationReport(ok=False)

    source, report.extracted = _source(code)
    tree, problems = parse_reward(source)
    if tree is None or problems:
        report.errors = [
            CodeIssue(kind="compile", message=p.message, line=p.line, col=p.col, fix=p.fix) for p in problems
        ]
        report.timings_ms["total"] = _ms(started)
        return report

    read = inputs_read(tree)
    report.takes_obs_dict = read.takes_dict
    report.inputs_used = list(read.names)
    if read.dynamic_keys:
        report.warnings.append(
            "the code reads obs with computed keys or passes obs on whole; inputs_used lists only the constant keys."
        )
    if space is not None:
        report.inputs_unknown = [n for n in read.names if n not in space]
        for name in report.inputs_unknown:
            report.errors.append(
                CodeIssue(
                    kind="contract",
                    message=f"the code reads {name!r}, which the observation space does not have",
                    line=next(iter(read.lines.get(name, [])), None),
                    fix=f"Use only these observations: {', '.join(sorted(space))}.",
                )
            )

    obs = _samples(read.names, space, sample_inputs, batch, report)
    pool = load_pool()
    targets, plan = _targets(spurious or [], list(obs), pool, spec)
    # A spurious component no observation carries is checked through the returned term that names it.
    sites = term_sites(tree)
    term_targets = {
        name: keys
        for name, (mapped, inputs) in plan.items()
        if not inputs and (keys := [k for k in sites if k == name or (mapped and _normalized(k) == mapped)])
    }

    box = sandbox or default_sandbox()
    arrays = observation_arrays(obs)
    try:
        meta, _ = box.request(
            {
                "op": "validate",
                "code": source,
                "targets": targets,
                "term_targets": term_targets,
                "n_perturbations": int(n_perturbations),
            },
            arrays,
            timeout_s,
        )
    except CRWMError as e:
        report.errors.append(CodeIssue(kind="sandbox", message=str(e), fix="Retry; if it persists, simplify the code."))
        report.timings_ms["total"] = _ms(started)
        return report
    report.isolation, report.isolation_note = box.isolation, box.isolation_note
    report.timings_ms["worker"] = float(meta.get("worker_ms", 0.0))
    if not meta.get("ok"):
        error = meta.get("error", {})
        report.errors.append(
            CodeIssue(
                kind=error.get("kind", "runtime"),
                message=describe_error(error),
                line=error.get("line"),
                col=error.get("col"),
                fix=error.get("fix", ""),
            )
        )
        report.timings_ms["total"] = _ms(started)
        return report

    report.torch_inputs = meta["torch_inputs"]
    report.components_returned = list(meta["components"])
    report.deterministic = meta["deterministic"]
    report.single_step_ok = meta["single_step_ok"]
    report.warnings += meta["warnings"]
    if not report.deterministic:
        report.warnings.append("two calls on the same inputs gave different totals; the reward is not deterministic.")
    if not report.single_step_ok:
        failure = meta["single_step_error"] or {}
        report.errors.append(
            CodeIssue(
                kind="contract",
                message=f"the reward fails on a single step (batch of 1): {failure.get('message', '')}",
                line=failure.get("line"),
                fix="Do not index a fixed batch size or squeeze the batch dimension away.",
            )
        )
    finite = {"total": meta["total"], **meta["components"]}
    report.nonfinite = {k: Finite(**v) for k, v in finite.items() if v["nan"] or v["inf"]}
    if report.nonfinite:
        report.warnings.append("NaN or inf on the sample inputs in: " + ", ".join(report.nonfinite))
    report.timings_ms |= {k[:-3] if k.endswith("_ms") else k: float(v) for k, v in meta["timings"].items()}
    report.verdicts = [
        _verdict(
            name,
            plan[name],
            meta["static"].get(name),
            meta["dynamic"].get(name),
            report.components_returned,
            pool,
            read.lines,
        )
        for name in dict.fromkeys(spurious or [])
    ]
    report.ok = not report.errors
    report.timings_ms["total"] = _ms(started)
    return report


def _source(code: str) -> tuple[str, bool]:
    """The code to validate, and whether it was taken out of a reply (fenced, or prose around bare code)."""
    if "```" in code or "~~~" in code:
        return extract_reward_code(code), True
    try:
        ast.parse(code)
    except (SyntaxError, ValueError):
        try:
            extracted = extract_reward_code(code)
        except CRWMError:
            return code, False  # report the syntax error of the text as given
        return extracted, extracted.strip() != code.strip()
    return code, False


def _samples(
    names: list[str],
    space: Mapping[str, list[int]] | None,
    given: Mapping[str, Any] | None,
    batch: int,
    report: ValidationReport,
) -> dict[str, np.ndarray]:
    if given is not None:
        obs = {k: np.asarray(v, dtype=np.float64) for k, v in observation_arrays(given).items()}
        obs = {k.split(":", 1)[1]: v for k, v in obs.items()}
        missing = [n for n in names if n not in obs]
        if missing:
            raise InputError(f"sample_inputs lack {missing}, which the code reads; add arrays for them.")
        report.input_shapes = {k: list(v.shape[1:]) for k, v in obs.items()}
        return obs
    wanted = list(dict.fromkeys([*(space or {}), *names]))
    shapes, notes = sample_shapes(wanted, space)
    for name in names:
        if name in notes and space is None:
            report.warnings.append(f"{name}: {notes[name]}")
    report.input_shapes = shapes
    return sample_inputs(shapes, batch)


def carriers(component: str, keys: list[str], pool: Pool, spec: TaskSpec | None) -> tuple[str | None, list[str]]:
    """The pool component a spurious name maps to, and the observation keys that carry it."""
    mapped = _normalized(component)
    names = {component} | ({mapped} if mapped else set())
    aliases = set(pool.get(mapped).aliases) if mapped else set()
    sources = {spec.component_sources.get(n) for n in names} if spec is not None else set()
    out = []
    for key in keys:
        if key in names or key in aliases or key in sources or (mapped and _normalized(key) == mapped):
            out.append(key)
    return mapped, out


def _targets(
    spurious: list[str], keys: list[str], pool: Pool, spec: TaskSpec | None
) -> tuple[dict[str, list[str]], dict[str, tuple[str | None, list[str]]]]:
    plan = {name: carriers(name, keys, pool, spec) for name in dict.fromkeys(spurious)}
    return {name: inputs for name, (_, inputs) in plan.items() if inputs}, plan


def _verdict(
    name: str,
    plan: tuple[str | None, list[str]],
    static: Mapping[str, Any] | None,
    dynamic: Mapping[str, Any] | None,
    returned: list[str],
    pool: Pool,
    lines: Mapping[str, list[int]],
) -> ComponentVerdict:
    mapped, inputs = plan
    terms = [k for k in returned if k == name or (mapped and _normalized(k) == mapped)]

    def verdict(
        verdict: Verdict, static: str, dynamic: str, why: str, lines: list[int] | None = None
    ) -> ComponentVerdict:
        return ComponentVerdict(
            component=name,
            pool_component=mapped,
            inputs=inputs,
            terms=terms,
            verdict=verdict,
            static=static,
            dynamic=dynamic,
            lines=lines or [],
            why=why,
        )

    checked_terms = (dynamic or {}).get("terms") or []
    if not inputs and not checked_terms:
        carried = (
            f"the returned term(s) {terms} name it, but not at a plain top-level assignment, and"
            if terms
            else "nothing in this reward names it and"
        )
        return verdict(
            "unknown",
            "unknown",
            "not_run",
            f"{carried} no observation carries it, so nothing can be perturbed; return it as a named "
            "term, or map it to an observation (observation_space or the task's component_sources).",
        )
    s = static or {"verdict": "unknown", "reason": "no static result", "lines": []}
    d = dynamic or {"verdict": "not_run", "reason": "no dynamic result"}
    read_lines = sorted({ln for i in inputs for ln in lines.get(i, [])})
    if s["verdict"] == "depends" or d["verdict"] == "changed":
        found = []
        if s["verdict"] == "depends":
            found.append(f"static: {s['reason']}")
        if d["verdict"] == "changed":
            moved = ", ".join(inputs or [f"term {t!r}" for t in checked_terms])
            found.append(
                f"perturbing {moved} by scale {d.get('scale', 0):.3g} changed the total"
                + (f" ({d['reason']})" if d.get("reason") else "")
            )
        return verdict("present", s["verdict"], d["verdict"], "; ".join(found), s.get("lines") or read_lines)
    if s["verdict"] == "independent" and d["verdict"] == "identical":
        proof = f"{s['reason']}; the total stayed bit-identical over {d.get('runs', 0)} perturbations"
        return verdict("pruned", "independent", "identical", proof + " from 1e-3 to 1e4")
    reason = s.get("reason") if s["verdict"] != "independent" else d.get("reason", "")
    if d["verdict"] == "identical":
        why: str = f"the total did not change under perturbation, but the static proof failed: {reason}"
    else:
        why = str(reason)
    return verdict("unknown", s["verdict"], d["verdict"], why, read_lines)


@lru_cache(maxsize=4096)
def _normalized(name: str) -> str | None:
    """Pool component of a name under the default pool (normalization is ~4 ms per name; names repeat)."""
    return _normalize_uncached(name).component


def _ms(t0: float) -> float:
    return round((time.perf_counter() - t0) * 1000, 3)
