"""End to end: a dataset (step + macro tables) -> prior -> joint optimization -> CRWM artifact."""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from crwm.artifact import CRWMArtifact, Provenance
from crwm.dataset import read_macro_table, read_step_table, transition_pairs
from crwm.distill.optimize import DistillConfig, FitResult, LaggedData, fit, lag_scale, standardize
from crwm.distill.scoring import DEFAULT_EDGE_SCORE, EDGE_SCORES, edge_scores
from crwm.errors import DatasetError, InputError
from crwm.graph import two_means_threshold
from crwm.prior import DEFAULT_PROVIDER, PriorContext, RawPrior, get_provider, no_prior, to_prior
from crwm.prior.base import PriorScale, candidate_mask

STEPS_FILE, MACRO_FILE = "steps.parquet", "macro.parquet"


@dataclass
class Dataset:
    steps: pa.Table
    macro: pa.Table | None
    sha256: str


def read_dataset(path: str | Path) -> Dataset:
    """A dataset folder with steps.parquet and (optionally) macro.parquet."""
    p = Path(path)
    if not p.is_dir():
        raise InputError(
            f"dataset {str(p)!r} is not a folder; pass the folder holding {STEPS_FILE} and {MACRO_FILE}."
        )
    steps_path, macro_path = p / STEPS_FILE, p / MACRO_FILE
    if not steps_path.is_file():
        raise DatasetError(f"{str(p)!r} has no {STEPS_FILE}; distillation needs the recorded trajectories.")
    h = hashlib.sha256()
    for f in (steps_path, macro_path):
        if f.is_file():
            h.update(f.read_bytes())
    macro = read_macro_table(macro_path) if macro_path.is_file() else None
    return Dataset(read_step_table(steps_path), macro, h.hexdigest())


@dataclass
class Distilled:
    artifact: CRWMArtifact
    fit: FitResult
    raw: RawPrior
    data: LaggedData
    scores: dict[str, np.ndarray]


def estimate_prior(
    macro: pa.Table | None,
    variables: list[str],
    provider: str,
    seed: int = 0,
    bootstrap: int = 50,
    descriptions: dict[str, str] | None = None,
) -> RawPrior:
    if provider == "none":
        return no_prior(variables)
    if macro is None:
        raise DatasetError(
            f"prior provider {provider!r} needs a macro table ({MACRO_FILE}); add it or use --prior none."
        )
    raw = get_provider(provider).estimate(macro, variables, PriorContext(descriptions or {}, seed, bootstrap))
    if raw.variables != variables:
        raise InputError(
            f"prior provider {provider!r} returned variables {raw.variables}, expected {variables}."
        )
    return raw


def distill_tables(
    steps: pa.Table,
    macro: pa.Table | None,
    config: DistillConfig,
    provider: str = DEFAULT_PROVIDER,
    prior_scale: PriorScale = "sign",
    edge_score: str = DEFAULT_EDGE_SCORE,
    provenance: Provenance | None = None,
    checkpoint: str | Path | None = None,
    on_step: Callable[[int, int], None] | None = None,
    descriptions: dict[str, str] | None = None,
) -> Distilled:
    """Distill a CRWM from the tables; returns the artifact and what went into it.

    `descriptions` (task id -> text) reach the prior provider, for priors that read language.
    """
    if edge_score not in EDGE_SCORES:
        raise InputError(f"edge score {edge_score!r} is unknown; choose one of {', '.join(EDGE_SCORES)}.")
    tr = transition_pairs(steps)
    data = standardize(tr)
    name = "none" if config.prior == "none" else provider
    raw = estimate_prior(macro, data.variables, name, config.seed, descriptions=descriptions)
    scale = lag_scale(data)
    M_prior, M_conf = to_prior(raw, scale, prior_scale)
    result = fit(data, M_prior, M_conf, config, checkpoint=checkpoint, on_step=on_step)
    scores = edge_scores(result.model, data.prev, data.mask, seed=config.seed)
    es = scores[edge_score]
    tau = two_means_threshold(es[candidate_mask(data.n)])
    prov = provenance or Provenance(kind="collected", tasks=tr.tasks)
    artifact = CRWMArtifact.from_matrices(
        result.M_inv,
        data.variables,
        prov,
        edge_score=es,
        M_prior=M_prior,
        M_conf=M_conf,
        hyperparameters={
            **asdict(config),
            "prior_provider": raw.provider,
            "prior_scale": prior_scale,
            "prior_lag_scale": scale,
            "edge_score": edge_score,
            "alpha": 1.0,
        },
        metrics={
            "mse": result.mse,
            "h": result.h,
            "tau": tau,
            "n_edges": int((es[candidate_mask(data.n)] > tau).sum()),
            "n_transitions": int(data.prev.shape[0]),
            "persistence": result.diag.tolist(),
            "history": result.history,
            "prior_notes": raw.notes,
            "standardization": {"mean": data.mean.tolist(), "std": data.std.tolist()},
        },
    )
    return Distilled(artifact, result, raw, data, scores)
