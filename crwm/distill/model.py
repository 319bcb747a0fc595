"""Explicit Mechanism Decoupling: M_inst(s) = M_inv ⊙ (1 + M_trans(s; θ)), self-persistence outside M_inv.

Shapes: n variables (score last), a batch s of shape (b, n). Convention `M[i, j]`: j -> i, so the
prediction is `pred[b, i] = sum_j M_inst[b, i, j] * s[b, j] + diag[i] * s[b, i]`.

Self-loops live in `diag`, not in `M_inv`: persistence is not a causal edge, and keeping it out of
the skeleton keeps it out of the DAG term, the prior term and the metrics. `M_trans` is bounded,
`bound * tanh(.)`, because its scale against `M_inv` is not identified and an unbounded modulator lets
transient edges drift to any size.
"""

from __future__ import annotations

import torch
from torch import nn


class EMD(nn.Module):
    """The learnable skeleton `M_inv`, persistence `diag` and, unless static, the transient MLP θ.

    `allowed` (n, n) is 1 where an edge may exist (off-diagonal, nothing out of score; with a hard
    prior mask, only the prior's edges).
    """

    allowed: torch.Tensor

    def __init__(
        self, n: int, allowed: torch.Tensor, hidden: int = 32, bound: float = 2.0, emd: bool = True
    ) -> None:
        super().__init__()
        self.n = n
        self.bound = bound
        self.W = nn.Parameter(torch.zeros(n, n))
        self.diag = nn.Parameter(torch.zeros(n))
        self.register_buffer("allowed", allowed.float())
        self.net: nn.Sequential | None = None
        if emd:
            out = nn.Linear(hidden, n * n)
            # Start static: M_trans = 0, so the skeleton explains what it can before transients kick in.
            nn.init.zeros_(out.weight)
            nn.init.zeros_(out.bias)
            self.net = nn.Sequential(nn.Linear(n, hidden), nn.Tanh(), out)

    @property
    def M_inv(self) -> torch.Tensor:
        return self.W * self.allowed

    def M_trans(self, s: torch.Tensor) -> torch.Tensor:
        """(b, n, n) transient modulation in (-bound, bound); zeros for the static model."""
        if self.net is None:
            return torch.zeros(s.shape[0], self.n, self.n, dtype=s.dtype)
        return self.bound * torch.tanh(self.net(s).view(-1, self.n, self.n))

    def M_inst(self, s: torch.Tensor) -> torch.Tensor:
        return self.M_inv * (1.0 + self.M_trans(s))

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        """Predicted s_t from s_{t-1}, shape (b, n)."""
        persistence = self.diag * s
        if self.net is None:
            return s @ self.M_inv.T + persistence
        # A broadcast product summed over j runs ~4x faster than einsum on one CPU thread.
        return (self.M_inst(s) * s[:, None, :]).sum(2) + persistence


def dag_h(M: torch.Tensor, alpha: float = 1.0) -> torch.Tensor:
    """DAGMA's h(M) = -log det(alpha I - M ⊙ M) + n log alpha; zero iff M is acyclic (in its domain)."""
    n = M.shape[0]
    sign, logabsdet = torch.linalg.slogdet(alpha * torch.eye(n, dtype=M.dtype) - M * M)
    if sign <= 0:
        return torch.tensor(float("inf"), dtype=M.dtype)
    return -logabsdet + n * torch.log(torch.tensor(alpha, dtype=M.dtype))


def masked_mse(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean squared error over the entries a task actually has."""
    return ((pred - target) ** 2 * mask).sum() / mask.sum().clamp_min(1.0)


def soft_fusion(M: torch.Tensor, M_prior: torch.Tensor, M_conf: torch.Tensor, gamma: float) -> torch.Tensor:
    """gamma * ||M_conf ⊙ (M_inv - M_prior)||_F^2."""
    return gamma * ((M_conf * (M - M_prior)) ** 2).sum()
