"""The alignment picture: ROC curve of R̄ and the R̄ histograms of successful and failed trajectories."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np


def plot_alignment(
    fpr: np.ndarray,
    tpr: np.ndarray,
    auc: float,
    mean_success: np.ndarray,
    mean_failure: np.ndarray,
    path: str | Path,
    title: str = "",
) -> Path:
    """Write a two-panel PNG atomically and return its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, (ax_roc, ax_hist) = plt.subplots(1, 2, figsize=(10, 4.2))
    ax_roc.plot(fpr, tpr, color="tab:blue", lw=2, label=f"R̄ (AUC = {auc:.3f})")
    ax_roc.plot([0, 1], [0, 1], color="grey", ls="--", lw=1, label="chance")
    ax_roc.set(xlabel="false-positive rate (failures above threshold)",
               ylabel="true-positive rate (successes above threshold)", xlim=(0, 1), ylim=(0, 1.01))
    ax_roc.set_title("ROC of the mean reward R̄(τ)")
    ax_roc.legend(loc="lower right")
    both = np.concatenate([mean_success, mean_failure])
    lo, hi = float(both.min()), float(both.max())
    bins = np.linspace(lo, hi, 31) if hi > lo else np.linspace(lo - 0.5, lo + 0.5, 3)
    ax_hist.hist(mean_success, bins=bins, alpha=0.6, color="tab:green", label=f"success (n={mean_success.size})")
    ax_hist.hist(mean_failure, bins=bins, alpha=0.6, color="tab:red", label=f"failure (n={mean_failure.size})")
    ax_hist.set(xlabel="R̄(τ): mean reward over the trajectory's steps", ylabel="trajectories")
    ax_hist.set_title("R̄ by class")
    ax_hist.legend()
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".png", dir=path.parent)
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=110)
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path
