"""Graph queries on a CRWM: the 2-means threshold, active edges, valid / spurious / not_covered, subgraphs."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from crwm.artifact import CRWMArtifact
from crwm.errors import InputError


def two_means_split(values: Iterable[float]) -> tuple[float, float, float]:
    """Exact 1-D 2-means on |values|: returns (tau, mu_noise, mu_signal).

    Every entry is a point. The optimum of 1-D 2-means is a split of the sorted values, so we
    sort and scan all n-1 splits with prefix sums (O(n log n)); ties go to the first split.
    Degenerate input: empty or non-finite raises InputError; when all values are equal (one
    value included) there is no noise cluster, mu_noise = 0 and tau = value / 2, so all-zero
    input gives tau = 0 and no entry exceeds it.
    """
    x = np.abs(np.asarray(list(values) if not isinstance(values, np.ndarray) else values, dtype=np.float64)).ravel()
    if x.size == 0:
        raise InputError("two_means_threshold got no values; pass at least one edge score.")
    if not np.isfinite(x).all():
        raise InputError(
            f"two_means_threshold got {int((~np.isfinite(x)).sum())} non-finite values; edge scores must be finite."
        )
    x = np.sort(x)
    if x[0] == x[-1]:
        return float(x[0] / 2), 0.0, float(x[0])
    n = x.size
    c1 = np.cumsum(x)
    c2 = np.cumsum(x * x)
    k = np.arange(1, n)  # size of the low cluster
    s_lo, q_lo = c1[:-1], c2[:-1]
    s_hi, q_hi = c1[-1] - s_lo, c2[-1] - q_lo
    sse = (q_lo - s_lo**2 / k) + (q_hi - s_hi**2 / (n - k))
    # Splits between equal values are not real splits.
    sse = np.where(x[1:] > x[:-1], sse, np.inf)
    best = int(np.argmin(sse))
    mu_lo = s_lo[best] / k[best]
    mu_hi = s_hi[best] / (n - k[best])
    return float((mu_lo + mu_hi) / 2), float(mu_lo), float(mu_hi)


def two_means_threshold(values: Iterable[float]) -> float:
    """tau = midpoint of the two centroids of exact 1-D 2-means on |values| (see `two_means_split`)."""
    return two_means_split(values)[0]


@dataclass(frozen=True)
class Edge:
    source: str
    target: str
    weight: float  # edge score / max edge score over active edges, in [0, 1]
    sign: int  # sign of M_inv

    def triplet(self) -> list[object]:
        return [self.source, self.target, round(self.weight, 4), self.sign]


@dataclass(frozen=True)
class Classification:
    valid: list[str]
    spurious: list[str]
    not_covered: list[str]


@dataclass
class CausalGraph:
    """The thresholded global graph of a CRWM artifact; tau is computed once, on the whole matrix."""

    artifact: CRWMArtifact
    tau: float = field(init=False)
    active: np.ndarray = field(init=False)  # (n, n) bool, active[i, j]: j -> i

    def __post_init__(self) -> None:
        a = self.artifact
        n = len(a.variables)
        self.index = {v: i for i, v in enumerate(a.variables)}
        s = self.index[a.score]
        cand = ~np.eye(n, dtype=bool)
        cand[:, s] = False  # the score is a sink: nothing goes out of it
        self.candidates = cand
        es = np.abs(a.matrix("edge_score"))
        self.tau = two_means_threshold(es[cand])
        self.active = cand & (es > self.tau)
        self._reach = self._reaches_score()

    @property
    def score(self) -> str:
        return self.artifact.score

    def _reaches_score(self) -> np.ndarray:
        n = len(self.artifact.variables)
        s = self.index[self.score]
        reach = np.zeros(n, bool)
        reach[s] = True
        frontier = [s]
        while frontier:
            i = frontier.pop()
            for j in np.flatnonzero(self.active[i]):  # j -> i
                if not reach[j]:
                    reach[j] = True
                    frontier.append(int(j))
        return reach

    def edges(self, nodes: Iterable[str] | None = None) -> list[Edge]:
        """Active edges, strongest first; restricted to edges between `nodes` when given."""
        a = self.artifact
        es = np.abs(a.matrix("edge_score"))
        M = a.matrix("M_inv")
        top = float(es[self.active].max()) if self.active.any() else 1.0
        keep = None if nodes is None else {self.index[v] for v in nodes if v in self.index}
        out = []
        for i, j in zip(*np.nonzero(self.active), strict=True):
            if keep is not None and (i not in keep or j not in keep):
                continue
            out.append(Edge(a.variables[j], a.variables[i], float(es[i, j] / top), int(np.sign(M[i, j]) or 1)))
        return sorted(out, key=lambda e: (-e.weight, e.source, e.target))

    def is_valid(self, variable: str) -> bool:
        return bool(self._reach[self.index[variable]]) and variable != self.score

    def classify(self, components: Iterable[str] | None = None) -> Classification:
        """valid: a directed path to score; spurious: a CRWM variable without one; not_covered: not a variable."""
        names = [v for v in self.artifact.variables if v != self.score] if components is None else list(components)
        valid, spurious, not_covered = [], [], []
        for c in dict.fromkeys(names):
            if c == self.score:
                continue
            if c not in self.index:
                not_covered.append(c)
            elif self.is_valid(c):
                valid.append(c)
            else:
                spurious.append(c)
        return Classification(valid, spurious, not_covered)

    def subgraph_nodes(self, components: Iterable[str]) -> list[str]:
        """The components, plus score and the intermediate nodes on their directed paths to score."""
        n = len(self.artifact.variables)
        start = [self.index[c] for c in components if c in self.index]
        down = np.zeros(n, bool)  # reachable from some component
        frontier = list(start)
        down[start] = True
        while frontier:
            j = frontier.pop()
            for k in np.flatnonzero(self.active[:, j]):  # j -> k
                if not down[k]:
                    down[k] = True
                    frontier.append(int(k))
        on_path = down & self._reach
        keep = set(np.flatnonzero(on_path)) | set(start)
        if start:
            keep.add(self.index[self.score])
        return [v for i, v in enumerate(self.artifact.variables) if i in keep]

    def effect_on_score(self) -> dict[str, float]:
        """Signed total effect of each variable on score along active paths: sum over paths of edge products."""
        M = np.where(self.active, self.artifact.matrix("M_inv"), 0.0)
        n = M.shape[0]
        total = np.zeros((n, n))
        power = np.eye(n)
        for _ in range(n):
            power = M @ power
            total += power
            if not power.any():
                break
        s = self.index[self.score]
        return {v: float(total[s, i]) for i, v in enumerate(self.artifact.variables) if i != s}
