"""The joint optimization (Alg. 1): reconstruction + DAGMA h + soft fusion, solved by an augmented Lagrangian.

    L(M_inv, θ) = E ||s_t - M_inst(s_{t-1}) s_{t-1} - diag ⊙ s_{t-1}||²  (masked, pooled over tasks)
                + γ ||M_conf ⊙ (M_inv - M_prior)||²_F
                + λ h(M_inv) + (ρ / 2) h(M_inv)²
Inner loop: Adam on mini-batches. Outer loop: λ ← λ + ρ h, and ρ ← 10 ρ when h fell by less than a
quarter. A step that leaves DAGMA's domain (det(I - M_inv ⊙ M_inv) <= 0) is undone and retried with
half the step size. Deterministic for a seed; checkpoints atomically and resumes from them.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from crwm.dataset import Transitions
from crwm.distill.model import EMD, dag_h, masked_mse, soft_fusion
from crwm.errors import DatasetError, InputError
from crwm.prior.base import candidate_mask

PriorMode = Literal["soft", "hard", "none"]


@dataclass
class DistillConfig:
    """Hyper-parameters of the joint optimization; the switches give the paper's ablations.

    emd: False is the static ablation (M_trans ≡ 0). prior: "soft" (confidence-weighted fusion),
    "hard" (M_inv restricted to M_prior's edges, no fusion term), "none" (no prior). dag: False drops
    λ h and the ALM updates.
    """

    gamma: float = 1.0
    lambda0: float = 0.1
    rho0: float = 1.0
    rho_max: float = 1e4
    outer: int = 6
    inner: int = 300
    batch: int = 512
    lr: float = 3e-3
    hidden: int = 32
    bound: float = 2.0
    emd: bool = True
    prior: PriorMode = "soft"
    dag: bool = True
    seed: int = 0
    threads: int = 1

    def __post_init__(self) -> None:
        if self.prior not in ("soft", "hard", "none"):
            raise InputError(f"prior mode {self.prior!r} is unknown; use soft, hard or none.")
        for key in ("outer", "inner", "batch", "hidden", "threads"):
            if getattr(self, key) < 1:
                raise InputError(f"{key}={getattr(self, key)} must be at least 1.")
        if self.gamma < 0 or self.lr <= 0 or self.bound <= 0:
            raise InputError("gamma must be >= 0, lr and bound > 0.")

    @property
    def steps(self) -> int:
        return self.outer * self.inner


@dataclass
class LaggedData:
    """Standardized lagged pairs; absent entries are 0 in `prev`/`next` and False in `mask`."""

    prev: torch.Tensor
    next: torch.Tensor
    mask: torch.Tensor
    variables: list[str]
    mean: np.ndarray
    std: np.ndarray

    @property
    def n(self) -> int:
        return len(self.variables)


def standardize(tr: Transitions) -> LaggedData:
    """Per-variable z-scores over the steps where the variable is present (pooled across tasks)."""
    if len(tr.prev) < 10:
        raise DatasetError(
            f"only {len(tr.prev)} transitions; distillation needs at least 10 consecutive steps."
        )
    both = np.concatenate([tr.prev, tr.next])
    m = np.concatenate([tr.mask, tr.mask])
    cnt = m.sum(0)
    missing = [v for v, c in zip(tr.variables, cnt, strict=True) if c == 0]
    if missing:
        raise DatasetError(f"variables {missing} are never present in the step table; drop them.")
    mean = (both * m).sum(0) / cnt
    std = np.sqrt((((both - mean) ** 2) * m).sum(0) / cnt)
    const = [v for v, s in zip(tr.variables, std, strict=True) if s == 0]
    if const:
        raise DatasetError(
            f"variables {const} are constant wherever present; they carry no dynamics, drop them."
        )

    def z(x: np.ndarray) -> torch.Tensor:
        return torch.tensor(np.where(tr.mask, (x - mean) / std, 0.0), dtype=torch.float32)

    return LaggedData(
        z(tr.prev), z(tr.next), torch.tensor(tr.mask, dtype=torch.float32), list(tr.variables), mean, std
    )


def lag_scale(data: LaggedData) -> float:
    """A typical edge magnitude of an unregularized lag fit: median |OLS coefficient| above 2-means."""
    from crwm.graph import two_means_threshold

    B = ols_var(data)
    vals = np.abs(B[candidate_mask(data.n)])
    tau = two_means_threshold(vals)
    return float(np.median(vals[vals > tau])) if (vals > tau).any() else float(vals.mean())


def ols_var(data: LaggedData, ridge: float = 1e-6) -> np.ndarray:
    """Per-target least squares of s_t[i] on all of s_{t-1} (self included) over rows where i is present."""
    X = data.prev.double().numpy()
    Y = data.next.double().numpy()
    mask = data.mask.numpy() > 0
    n = data.n
    B = np.zeros((n, n))
    for i in range(n):
        r = mask[:, i]
        G = X[r].T @ X[r] + ridge * np.eye(n)
        B[i] = np.linalg.solve(G, X[r].T @ Y[r, i])
    np.fill_diagonal(B, 0.0)
    return B


@dataclass
class FitResult:
    model: EMD
    M_inv: np.ndarray
    diag: np.ndarray
    history: list[dict[str, float]] = field(default_factory=list)
    h: float = 0.0
    mse: float = 0.0
    resumed_from: int = 0


def _key(config: DistillConfig, data: LaggedData, M_prior: np.ndarray, M_conf: np.ndarray) -> str:
    """Identifies a run so that a checkpoint is only resumed for the same data, prior and settings."""
    h = hashlib.sha256(json.dumps(asdict(config), sort_keys=True).encode())
    for a in (data.prev.numpy(), data.next.numpy(), data.mask.numpy(), M_prior, M_conf):
        h.update(np.ascontiguousarray(a, dtype=np.float32).tobytes())
    return h.hexdigest()


def _save(path: Path, state: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(fd)
    try:
        torch.save(state, tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def fit(
    data: LaggedData,
    M_prior: np.ndarray | None,
    M_conf: np.ndarray | None,
    config: DistillConfig,
    checkpoint: str | Path | None = None,
    checkpoint_every: int = 200,
    on_step: Callable[[int, int], None] | None = None,
) -> FitResult:
    """Run the ALM; `on_step(done, total)` reports progress. Resumes from `checkpoint` when it matches."""
    torch.set_num_threads(config.threads)
    n = data.n
    P = np.zeros((n, n)) if M_prior is None else np.asarray(M_prior, float)
    C = np.zeros((n, n)) if M_conf is None or config.prior == "none" else np.asarray(M_conf, float)
    if P.shape != (n, n) or C.shape != (n, n):
        raise InputError(f"M_prior/M_conf must be ({n}, {n}) over {data.variables}.")
    allowed = candidate_mask(n)
    if config.prior == "hard":
        if not (P != 0).any():
            raise InputError("the hard-mask ablation needs a prior with edges; pick a provider or use soft.")
        allowed = allowed & (P != 0)
        C = np.zeros((n, n))
    torch.manual_seed(config.seed)
    model = EMD(n, torch.tensor(allowed), config.hidden, config.bound, config.emd)
    prior_t = torch.tensor(P, dtype=torch.float32)
    conf_t = torch.tensor(C, dtype=torch.float32)
    opt = torch.optim.Adam(model.parameters(), lr=config.lr)
    gen = torch.Generator().manual_seed(config.seed)
    lam, rho, h_prev = (config.lambda0, config.rho0, float("inf")) if config.dag else (0.0, 0.0, 0.0)
    step, history = 0, []
    key = _key(config, data, P, C)
    ckpt = Path(checkpoint) if checkpoint else None
    resumed = 0
    if ckpt is not None and ckpt.is_file():
        state = torch.load(ckpt, weights_only=False)
        if state.get("key") == key:
            model.load_state_dict(state["model"])
            opt.load_state_dict(state["opt"])
            gen.set_state(state["rng"])
            lam, rho, h_prev, step, history = (
                state["lam"],
                state["rho"],
                state["h_prev"],
                state["step"],
                state["history"],
            )
            resumed = step
    N = data.prev.shape[0]
    total = config.steps
    while step < total:
        idx = torch.randint(N, (min(config.batch, N),), generator=gen)
        x, y, m = data.prev[idx], data.next[idx], data.mask[idx]
        saved = [p.detach().clone() for p in model.parameters()]
        for _ in range(8):
            opt.zero_grad()
            mse = masked_mse(model(x), y, m)
            loss = mse + soft_fusion(model.M_inv, prior_t, conf_t, config.gamma)
            if config.dag:
                h = dag_h(model.M_inv)
                loss = loss + lam * h + 0.5 * rho * h * h
            loss.backward()
            opt.step()
            if not config.dag or torch.isfinite(dag_h(model.M_inv.detach())):
                break
            # Out of DAGMA's domain: undo the step and retry with a smaller one.
            with torch.no_grad():
                for p, s in zip(model.parameters(), saved, strict=True):
                    p.copy_(s)
            for g in opt.param_groups:
                g["lr"] *= 0.5
        step += 1
        if step % config.inner == 0:
            with torch.no_grad():
                h_now = float(dag_h(model.M_inv)) if config.dag else 0.0
            history.append({"step": step, "mse": float(mse.detach()), "h": h_now, "lambda": lam, "rho": rho})
            if config.dag:
                lam += rho * h_now
                if h_now > 0.25 * h_prev:
                    rho = min(rho * 10.0, config.rho_max)
                h_prev = h_now
        if ckpt is not None and (step % checkpoint_every == 0 or step == total):
            _save(
                ckpt,
                {
                    "key": key,
                    "model": model.state_dict(),
                    "opt": opt.state_dict(),
                    "rng": gen.get_state(),
                    "lam": lam,
                    "rho": rho,
                    "h_prev": h_prev,
                    "step": step,
                    "history": history,
                },
            )
        if on_step is not None:
            on_step(step, total)
    with torch.no_grad():
        mse_all = float(masked_mse(model(data.prev), data.next, data.mask))
        h_final = float(dag_h(model.M_inv))
    return FitResult(
        model=model,
        M_inv=model.M_inv.detach().double().numpy(),
        diag=model.diag.detach().double().numpy(),
        history=history,
        h=h_final,
        mse=mse_all,
        resumed_from=resumed,
    )
