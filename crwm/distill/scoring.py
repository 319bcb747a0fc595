"""Edge scores: which number per entry of the fitted model the 2-means threshold should split.

`|M_inv|` alone is not identified against M_trans: a transient edge can sit at any |M_inv| with a
matching modulation, which inflates it and pushes the 2-means split between transient and static
edges. The alternatives average what the model actually does over the data:
    abs_inv        |M_inv[i, j]|
    mean_inst      E_s |M_inst(s)[i, j]| = |M_inv[i, j]| · E_s |1 + M_trans(s)[i, j]|
    contribution   sqrt(E_s (M_inst(s)[i, j] s_j)^2), the RMS push of j on i in standardized units
and their square roots (`*_root`). 2-means on magnitudes is pulled by the heavy upper tail of a few
strong edges (a standardized edge can reach 2.5 next to typical 0.3), which leaves weak true edges
in the low cluster; the square root compresses that tail without changing the ranking.
bench/distill.py compares them; DEFAULT_EDGE_SCORE is its choice (best mean F1 and valid/spurious
accuracy at d = 20 over flip, gate and none; contribution_root was a close second).
"""

from __future__ import annotations

import numpy as np
import torch

from crwm.distill.model import EMD

EDGE_SCORES: tuple[str, ...] = (
    "abs_inv",
    "mean_inst",
    "contribution",
    "abs_inv_root",
    "mean_inst_root",
    "contribution_root",
)
DEFAULT_EDGE_SCORE = "mean_inst_root"


@torch.no_grad()
def edge_scores(
    model: EMD, prev: torch.Tensor, mask: torch.Tensor, max_rows: int = 4096, seed: int = 0
) -> dict[str, np.ndarray]:
    """Every edge score on a fixed random subsample of the transitions (rows weighted by presence)."""
    g = torch.Generator().manual_seed(seed)
    idx = torch.randperm(prev.shape[0], generator=g)[:max_rows]
    s, m = prev[idx], mask[idx]
    inst = model.M_inst(s)  # (b, n, n)
    present = m[:, :, None] * m[:, None, :]  # only pairs a task has
    w = present.sum(0).clamp_min(1.0)
    mean_inst = (inst.abs() * present).sum(0) / w
    contribution = torch.sqrt(((inst * s[:, None, :]) ** 2 * present).sum(0) / w)
    out = {
        "abs_inv": model.M_inv.abs(),
        "mean_inst": mean_inst * model.allowed,
        "contribution": contribution * model.allowed,
    }
    out.update({f"{k}_root": torch.sqrt(v) for k, v in list(out.items())})
    return {k: v.double().numpy() for k, v in out.items()}
