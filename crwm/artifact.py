"""The CRWM artifact: the distilled matrix with its variables, provenance and metrics, as versioned JSON.

Convention (the paper's): `M[i][j] != 0` means variable j causes variable i (j -> i).
"""

from __future__ import annotations

import datetime as _dt
import json
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from crwm import __version__
from crwm.atomic import atomic_path
from crwm.errors import ArtifactError

FORMAT_VERSION = 1
DEFAULT_ARTIFACT = "data/default_crwm.json"
Matrix = list[list[float]]


class Provenance(BaseModel):
    """Where an artifact came from. `kind="synthetic"` marks a graph not learned from collected data."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["synthetic", "collected"]
    tasks: list[str] = Field(default_factory=list)
    dataset_sha256: str | None = None
    command: str = ""
    crwm_version: str = __version__
    created: str = Field(default_factory=lambda: _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"))
    format_version: int = FORMAT_VERSION


class CRWMArtifact(BaseModel):
    """A distilled Causal Reward World Model over `variables` (which include the `score` node)."""

    model_config = ConfigDict(extra="forbid")

    M_inv: Matrix
    variables: list[str]
    score: str = "score"
    edge_score: Matrix
    M_prior: Matrix | None = None
    M_conf: Matrix | None = None
    hyperparameters: dict[str, Any] = Field(default_factory=dict)
    metrics: dict[str, Any] = Field(default_factory=dict)
    provenance: Provenance

    @model_validator(mode="after")
    def _check(self) -> CRWMArtifact:
        n = len(self.variables)
        dupes = sorted({v for v in self.variables if self.variables.count(v) > 1})
        if dupes:
            raise ValueError(f"variables {dupes} appear more than once; names must be unique.")
        if self.score not in self.variables:
            raise ValueError(f"score node {self.score!r} is not among the variables; add it or fix `score`.")
        for key in ("M_inv", "edge_score", "M_prior", "M_conf"):
            m = getattr(self, key)
            if m is None:
                continue
            if len(m) != n or any(len(row) != n for row in m):
                shape = (len(m), len(m[0]) if m else 0)
                raise ValueError(f"{key} has shape {shape}, expected ({n}, {n}) for {n} variables.")
            a = np.asarray(m, dtype=np.float64)
            if not np.isfinite(a).all():
                raise ValueError(f"{key} has {int((~np.isfinite(a)).sum())} non-finite entries; all must be finite.")
        return self

    @classmethod
    def from_matrices(
        cls,
        M_inv: np.ndarray,
        variables: list[str],
        provenance: Provenance,
        edge_score: np.ndarray | None = None,
        score: str = "score",
        **extra: Any,
    ) -> CRWMArtifact:
        """Build from numpy arrays; `edge_score` defaults to |M_inv|."""
        es = np.abs(M_inv) if edge_score is None else edge_score

        def lst(a: np.ndarray | None) -> Matrix | None:
            return None if a is None else np.asarray(a, dtype=np.float64).tolist()

        return cls(
            M_inv=lst(M_inv),  # type: ignore[arg-type]
            variables=list(variables),
            score=score,
            edge_score=lst(es),  # type: ignore[arg-type]
            M_prior=lst(extra.pop("M_prior", None)),
            M_conf=lst(extra.pop("M_conf", None)),
            provenance=provenance,
            **extra,
        )

    @property
    def is_synthetic(self) -> bool:
        return self.provenance.kind == "synthetic"

    def matrix(self, key: str = "M_inv") -> np.ndarray:
        m = getattr(self, key)
        if m is None:
            raise ArtifactError(f"the artifact has no {key}; it was distilled without it.")
        return np.asarray(m, dtype=np.float64)

    def save(self, path: str | Path) -> Path:
        """Write as JSON atomically."""
        with atomic_path(path) as tmp:
            Path(tmp).write_text(self.model_dump_json(indent=1))
        return Path(path)


def load_artifact(path: str | Path | None = None) -> CRWMArtifact:
    """Load and validate an artifact; `None` loads the packaged default. Errors say exactly what is wrong."""
    if path is None:
        ref = resources.files("crwm").joinpath(DEFAULT_ARTIFACT)
        if not ref.is_file():
            raise ArtifactError(
                "no CRWM artifact given and the package ships no default yet; "
                "distill one with `crwm distill DATA --out crwm.json` and pass it with --model."
            )
        text, where = ref.read_text(), "the packaged default artifact"
    else:
        p = Path(path)
        if not p.is_file():
            raise ArtifactError(f"CRWM artifact {str(p)!r} does not exist; pass the JSON written by `crwm distill`.")
        text, where = p.read_text(), repr(str(p))
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as e:
        raise ArtifactError(f"{where} is not valid JSON ({e}).") from None
    if not isinstance(raw, dict):
        raise ArtifactError(f"{where} must hold a JSON object with keys M_inv, variables, score, edge_score, ...")
    try:
        return CRWMArtifact.model_validate(raw)
    except ValidationError as e:
        problems = "; ".join(f"{'.'.join(map(str, err['loc'])) or 'artifact'}: {err['msg']}" for err in e.errors())
        raise ArtifactError(f"{where} is not a valid CRWM artifact: {problems}") from None


def from_peer(W: np.ndarray) -> np.ndarray:
    """Convert a peer's matrix (dagma, causal-learn: `W[i, j] != 0` means i -> j) to ours (j -> i)."""
    return np.asarray(W).T.copy()


def to_peer(M: np.ndarray) -> np.ndarray:
    """Convert our matrix (`M[i][j]`: j -> i) to the peers' convention (i -> j)."""
    return np.asarray(M).T.copy()
