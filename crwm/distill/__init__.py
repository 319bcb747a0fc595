"""CRWM distillation: the joint optimization of EMD, soft fusion and the DAG term, and artifact writing."""

from __future__ import annotations

from crwm.distill.optimize import DistillConfig, FitResult, LaggedData, fit, standardize
from crwm.distill.run import Distilled, distill_tables, read_dataset
from crwm.distill.scoring import DEFAULT_EDGE_SCORE, EDGE_SCORES, edge_scores

__all__ = [
    "DEFAULT_EDGE_SCORE",
    "EDGE_SCORES",
    "DistillConfig",
    "Distilled",
    "FitResult",
    "LaggedData",
    "distill_tables",
    "edge_scores",
    "fit",
    "read_dataset",
    "standardize",
]
