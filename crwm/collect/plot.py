"""The fitness spread of a collection as a PNG: one column of runs per task, with min/median/max marked."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np


def plot_fitness(fitness: Mapping[str, Sequence[float]], path: str | Path, title: str = "") -> Path:
    """Write a strip plot of each task's run fitness; returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = [t for t, v in fitness.items() if len(v)]
    fig, ax = plt.subplots(figsize=(max(4.0, 1.3 * len(tasks) + 1.5), 3.6), dpi=120)
    rng = np.random.default_rng(0)  # horizontal jitter only, so overlapping runs stay visible
    for i, task in enumerate(tasks):
        y = np.asarray(fitness[task], dtype=float)
        ax.scatter(i + rng.uniform(-0.15, 0.15, y.size), y, s=14, alpha=0.7)
        lo, med, hi = np.min(y), np.median(y), np.max(y)
        ax.hlines([lo, med, hi], i - 0.3, i + 0.3, colors=["0.5", "k", "0.5"], linewidths=[1, 2, 1])
    ax.set_xticks(range(len(tasks)), tasks, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("fitness")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title or "fitness over weight configurations (lines: min, median, max)", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path
