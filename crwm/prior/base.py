"""The prior-provider interface and the step from a raw effect matrix to (M_prior, M_conf).

A provider reads the macro table and returns `M_raw` over `variables + [score]` (our convention:
`M_raw[i, j]` is the effect of j on i; the score row holds effects on score, the score column is zero
because score is a sink). Providers register by name; the LLM-prior ablation registers one that also
reads task descriptions, which is why `PriorContext` carries them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np
import pyarrow as pa

from crwm.errors import InputError
from crwm.graph import two_means_threshold

EPS = 1e-8


@dataclass
class PriorContext:
    """What a provider may use besides the macro table: task descriptions (for language priors), a seed."""

    descriptions: dict[str, str] = field(default_factory=dict)
    seed: int = 0
    bootstrap: int = 50


@dataclass
class RawPrior:
    """A provider's answer. `M_raw` is (n, n) over `variables` (score last); `support` in [0, 1] optional."""

    M_raw: np.ndarray
    variables: list[str]
    provider: str
    support: np.ndarray | None = None
    notes: list[str] = field(default_factory=list)

    def edges_into_score(self, top: int = 10) -> list[tuple[str, float]]:
        """The strongest effects on score, largest magnitude first."""
        row = self.M_raw[-1, :-1]
        order = np.argsort(-np.abs(row), kind="stable")[:top]
        return [(self.variables[j], float(row[j])) for j in order if row[j] != 0]


class PriorProvider(Protocol):
    """Anything that turns a macro table into a raw effect matrix over the given variables."""

    name: str

    def estimate(self, macro: pa.Table, variables: list[str], context: PriorContext) -> RawPrior: ...


_REGISTRY: dict[str, Callable[[str | None], PriorProvider]] = {}


def register_provider(name: str, factory: Callable[[str | None], PriorProvider]) -> None:
    """Register `factory(argument) -> provider` under `name`; `--prior name:argument` passes the argument."""
    _REGISTRY[name] = factory


def provider_names() -> list[str]:
    return sorted(_REGISTRY)


def get_provider(spec: str) -> PriorProvider:
    """Resolve `name` or `name:argument` (e.g. `avici:/models/avici`) to a provider."""
    name, _, arg = spec.partition(":")
    if name not in _REGISTRY:
        raise InputError(f"prior provider {name!r} is unknown; choose one of: {', '.join(provider_names())}.")
    return _REGISTRY[name](arg or None)


def candidate_mask(n: int) -> np.ndarray:
    """Off-diagonal entries, none leaving score (the last variable)."""
    cand = ~np.eye(n, dtype=bool)
    cand[:, -1] = False
    return cand


PriorScale = Literal["sign", "raw"]


def to_prior(raw: RawPrior, scale: float, mode: PriorScale = "sign") -> tuple[np.ndarray, np.ndarray]:
    """(M_prior, M_conf) from M_raw.

    M_conf = |M_raw| / (max |M_raw| + eps), the paper's confidence. M_prior keeps topology and signs:
    edges are the entries above the 2-means threshold of sqrt|M_raw| (the root tames the heavy upper
    tail that otherwise leaves only a few edges above the split); with mode "sign" each edge gets the
    magnitude `scale` (a typical lag-fit coefficient, because M_raw's units are those of the macro
    table, not of the dynamics); with mode "raw" M_raw is rescaled so its edges' median is `scale`.
    """
    M = np.where(candidate_mask(raw.M_raw.shape[0]), raw.M_raw, 0.0)
    a = np.abs(M)
    conf = a / (a.max() + EPS)
    if not a.any():
        return np.zeros_like(M), conf
    vals = a[candidate_mask(M.shape[0])]
    tau = two_means_threshold(np.sqrt(vals))
    edge = np.sqrt(a) > tau
    if mode == "sign":
        prior = np.sign(M) * edge * scale
    elif mode == "raw":
        prior = M * (scale / (np.median(a[edge]) + EPS))
    else:
        raise InputError(f"prior scale mode {mode!r} is unknown; use 'sign' or 'raw'.")
    return prior, conf


def no_prior(variables: list[str]) -> RawPrior:
    n = len(variables)
    return RawPrior(np.zeros((n, n)), list(variables), "none")
