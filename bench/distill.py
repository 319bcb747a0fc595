"""Benchmark of the CRWM distillation against lagged peers on generated data with a known causal graph.

One command, one table:
    python bench/distill.py                              # default grid: d in {10, 20}, T = 20k, 5 seeds,
                                                         # flip / gate / none, plus d = 50 (one seed, timing)
    python bench/distill.py --d 10 20 --seeds 2 --no-d50 # a reduced grid
    python bench/distill.py --ablations                  # adds no-prior, hard-mask, no-DAG, raw-prior rows
    python bench/distill.py --sweep                      # gamma in {0.1, 1, 5}; N in {10, 20, 30} runs/task
At d = 50 lagged DAGMA is skipped (about 5 h at its default schedule here), so that cell times the others.
Every finished run is appended to `<out>/runs.jsonl`; a rerun skips what is there (resume). The table
is printed and written to `<out>/table.md` with a PNG plot next to it. Metrics are over off-diagonal
entries (self-loops are persistence, not edges) and exclude edges out of score.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch
from rich.console import Console
from rich.progress import Progress
from rich.table import Table
from sklearn.metrics import average_precision_score, roc_auc_score

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from crwm.artifact import from_peer  # noqa: E402
from crwm.dataset import transition_pairs  # noqa: E402
from crwm.distill.generator import GroundTruth, generate, random_ground_truth  # noqa: E402
from crwm.distill.optimize import DistillConfig, LaggedData, fit, lag_scale, ols_var, standardize  # noqa: E402
from crwm.distill.scoring import DEFAULT_EDGE_SCORE, EDGE_SCORES, edge_scores  # noqa: E402
from crwm.graph import two_means_threshold  # noqa: E402
from crwm.prior import get_provider, to_prior  # noqa: E402
from crwm.prior.base import PriorContext, candidate_mask  # noqa: E402

console = Console(width=200)
DAGMA_MAX_D = 50  # lagged DAGMA is skipped from here on (see run_cell)


def metrics(score: np.ndarray, gt: GroundTruth) -> dict[str, float]:
    """AUROC/AUPRC over candidates; F1, SHD, recalls and valid/spurious accuracy at the 2-means threshold."""
    cand = candidate_mask(gt.n)
    y, s = gt.edges[cand], np.abs(score[cand])
    tau = two_means_threshold(s)
    pred = np.zeros_like(gt.edges)
    pred[cand] = s > tau
    p = pred[cand]
    tp = int((p & y).sum())
    tr = gt.transient[cand]
    reach = _reaches_score(pred)
    valid = set(gt.valid)
    correct = [(v in valid) == bool(reach[i]) for i, v in enumerate(gt.variables[:-1])]
    return {
        "auroc": float(roc_auc_score(y, s)) if 0 < y.sum() < y.size else float("nan"),
        "auprc": float(average_precision_score(y, s)),
        "f1": 2 * tp / max(1, int(p.sum() + y.sum())),
        "shd": int((p != y).sum()),
        "rec_static": float((p & y & ~tr).sum() / max(1, (y & ~tr).sum())),
        "rec_transient": float((p & tr).sum() / tr.sum()) if tr.any() else float("nan"),
        "valid_acc": float(np.mean(correct)),
    }


def _reaches_score(active: np.ndarray) -> np.ndarray:
    n = active.shape[0]
    reach = np.zeros(n, bool)
    frontier = [n - 1]
    while frontier:
        i = frontier.pop()
        for j in np.flatnonzero(active[i]):
            if not reach[j]:
                reach[j] = True
                frontier.append(int(j))
    return reach


# ---- peers: each returns an (n, n) score matrix in our convention (j -> i) --------------------------------


def peer_ols(data: LaggedData) -> np.ndarray:
    return np.abs(ols_var(data))


def peer_lasso(data: LaggedData) -> np.ndarray:
    from sklearn.linear_model import LassoLarsIC

    X, Y, mask = data.prev.double().numpy(), data.next.double().numpy(), data.mask.numpy() > 0
    B = np.zeros((data.n, data.n))
    for i in range(data.n):
        r = mask[:, i]
        B[i] = LassoLarsIC(criterion="bic").fit(X[r], Y[r, i]).coef_
    np.fill_diagonal(B, 0.0)
    return np.abs(B)


def peer_dagma(data: LaggedData) -> np.ndarray:
    """DagmaLinear on stacked [s_{t-1}, s_t]; the lag block prev -> next, transposed to our convention."""
    from dagma.linear import DagmaLinear

    n = data.n
    X = np.concatenate([data.prev.double().numpy(), data.next.double().numpy()], axis=1)
    # Only lagged (prev -> next) and contemporaneous (next -> next) edges make sense in time.
    exclude = [(a, b) for a in range(2 * n) for b in range(n)]
    W = DagmaLinear(loss_type="l2").fit(X, lambda1=0.02, w_threshold=0.0, exclude_edges=exclude)
    L = from_peer(W[:n, n:])
    np.fill_diagonal(L, 0.0)
    return np.abs(L)


def peer_nonlinear(
    data: LaggedData, seed: int, steps: int = 1500, hidden: int = 16, lam: float = 2e-3
) -> np.ndarray:
    """A lagged MLP per target with a group-lasso on its inputs; score = norm of input j in net i."""
    torch.manual_seed(seed)
    n = data.n
    W1 = torch.nn.Parameter(0.1 * torch.randn(n, hidden, n))
    b1 = torch.nn.Parameter(torch.zeros(n, hidden))
    W2 = torch.nn.Parameter(0.1 * torch.randn(n, hidden))
    opt = torch.optim.Adam([W1, b1, W2], lr=3e-3)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        idx = torch.randint(data.prev.shape[0], (512,), generator=gen)
        x, y, m = data.prev[idx], data.next[idx], data.mask[idx]
        hid = torch.tanh(torch.einsum("bj,ihj->bih", x, W1) + b1)  # (b, n, hidden)
        pred = (hid * W2).sum(-1)
        loss = ((pred - y) ** 2 * m).sum() / m.sum() + lam * W1.norm(dim=1).sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
    S = W1.detach().norm(dim=1).double().numpy()
    np.fill_diagonal(S, 0.0)
    return S


# ---- one cell of the grid ------------------------------------------------------------------------------


def crwm_run(data: LaggedData, raw, config: DistillConfig, prior_scale: str = "sign") -> tuple[dict, float]:
    t0 = time.perf_counter()
    M_prior, M_conf = to_prior(raw, lag_scale(data), prior_scale)  # type: ignore[arg-type]
    result = fit(data, M_prior, M_conf, config)
    scores = edge_scores(result.model, data.prev, data.mask, seed=config.seed)
    return scores, time.perf_counter() - t0


def run_cell(
    d: int,
    regime: str,
    seed: int,
    T: int,
    ablations: bool,
    runs_per_task: int = 30,
    gamma: float = 1.0,
    base: DistillConfig | None = None,
) -> list[dict]:
    gt = random_ground_truth(d, regime, seed=seed)
    syn = generate(gt, T=T, seed=seed, runs_per_task=runs_per_task)
    data = standardize(transition_pairs(syn.steps))
    rows: list[dict] = []
    cell = {"d": d, "regime": regime, "seed": seed, "T": T, "N": runs_per_task, "gamma": gamma}
    raws = {}
    for name in ("intervention", "fitness"):
        raws[name] = get_provider(name).estimate(syn.macro, data.variables, PriorContext(seed=seed))
        m = metrics(np.abs(raws[name].M_raw), gt)
        row = gt.edges[-1, :-1]
        score_auroc = (
            float(roc_auc_score(row, np.abs(raws[name].M_raw[-1, :-1]))) if 0 < row.sum() < d else np.nan
        )
        rows.append({**cell, "method": f"prior:{name}", **m, "score_row_auroc": score_auroc, "time": 0.0})
    cfg = base or DistillConfig()
    cfg = DistillConfig(**{**cfg.__dict__, "seed": seed, "gamma": gamma})
    variants = {"crwm": (cfg, "sign"), "static": (DistillConfig(**{**cfg.__dict__, "emd": False}), "sign")}
    if ablations:
        variants.update(
            {
                "no_prior": (DistillConfig(**{**cfg.__dict__, "prior": "none"}), "sign"),
                "hard_mask": (DistillConfig(**{**cfg.__dict__, "prior": "hard"}), "sign"),
                "no_dag": (DistillConfig(**{**cfg.__dict__, "dag": False}), "sign"),
                "raw_prior": (cfg, "raw"),
            }
        )
    for name, (c, scale) in variants.items():
        scores, seconds = crwm_run(data, raws["intervention"], c, scale)
        rows.append({**cell, "method": name, **metrics(scores[DEFAULT_EDGE_SCORE], gt), "time": seconds})
        if name == "crwm":
            for key in EDGE_SCORES:
                rows.append({**cell, "method": f"crwm[{key}]", **metrics(scores[key], gt), "time": seconds})
    peers = {
        "ols_var": lambda: peer_ols(data),
        "lasso_var": lambda: peer_lasso(data),
        "dagma_lagged": lambda: peer_dagma(data),
        "nonlinear_lagged": lambda: peer_nonlinear(data, seed),
    }
    if d >= DAGMA_MAX_D:
        # Measured here: DagmaLinear on 2 x 51 stacked variables ran at ~10 iterations/s, so its default
        # 180k-iteration schedule would take ~5 h; the d = 50 cell times the rest.
        del peers["dagma_lagged"]
    for name, run in peers.items():
        t0 = time.perf_counter()
        S = run()
        seconds = time.perf_counter() - t0
        rows.append({**cell, "method": name, **metrics(S, gt), "time": seconds})
        rows.append({**cell, "method": f"{name}[root]", **metrics(np.sqrt(S), gt), "time": seconds})
    return rows


# ---- grid, resume, table -------------------------------------------------------------------------------


def load_done(path: Path) -> tuple[list[dict], set[tuple]]:
    rows = (
        [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.exists() else []
    )
    return rows, {_cell_key(r) for r in rows}


def _cell_key(r: dict) -> tuple:
    return (r["d"], r["regime"], r["seed"], r["T"], r["N"], r["gamma"])


def summarize(rows: list[dict], group: tuple[str, ...] = ("d", "regime", "method")) -> list[dict]:
    by: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        by[tuple(r[g] for g in group)].append(r)
    out = []
    keys = ("auroc", "auprc", "f1", "shd", "rec_static", "rec_transient", "valid_acc", "time")
    for k, rs in by.items():
        s = dict(zip(group, k, strict=True)) | {"seeds": len(rs)}
        for key in keys:
            vals = [r[key] for r in rs if r.get(key) is not None and not np.isnan(r[key])]
            s[key] = float(np.mean(vals)) if vals else float("nan")
        out.append(s)
    # Time as a ratio to lagged DAGMA in the same cells.
    dagma = {(s["d"], s["regime"]): s["time"] for s in out if s["method"] == "dagma_lagged"}
    for s in out:
        ref = dagma.get((s["d"], s["regime"]))
        s["time_vs_dagma"] = s["time"] / ref if ref else float("nan")
    return out


ORDER = [
    "crwm",
    "static",
    "no_prior",
    "hard_mask",
    "no_dag",
    "raw_prior",
    "ols_var",
    "lasso_var",
    "dagma_lagged",
    "nonlinear_lagged",
]


def _order(m: str) -> tuple[int, str]:
    base = m.split("[")[0]
    return (ORDER.index(base) if base in ORDER else len(ORDER), m)


def render(summary: list[dict], title: str) -> tuple[Table, str]:
    cols = [
        "d",
        "regime",
        "method",
        "seeds",
        "auroc",
        "auprc",
        "f1",
        "shd",
        "rec_static",
        "rec_transient",
        "valid_acc",
        "time",
        "time_vs_dagma",
    ]
    table = Table(title=title)
    for c in cols:
        table.add_column(c, no_wrap=c == "method")
    md = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for s in sorted(summary, key=lambda s: (s["d"], s["regime"], _order(s["method"]))):
        cells = [
            f"{s[c]:.3f}"
            if isinstance(s[c], float) and c not in ("time", "shd")
            else (f"{s[c]:.1f}" if isinstance(s[c], float) else str(s[c]))
            for c in cols
        ]
        table.add_row(*cells)
        md.append("| " + " | ".join(cells) + " |")
    return table, "\n".join(md)


def plot(summary: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = [m for m in ORDER if any(s["method"] == m for s in summary)]
    cells = sorted({(s["d"], s["regime"]) for s in summary})
    fig, axes = plt.subplots(2, 1, figsize=(max(6, 1.3 * len(cells)), 7), sharex=True)
    width = 0.8 / max(1, len(methods))
    for ax, key in zip(axes, ("auroc", "f1"), strict=True):
        for k, m in enumerate(methods):
            vals = [
                next((s[key] for s in summary if (s["d"], s["regime"], s["method"]) == (*c, m)), np.nan)
                for c in cells
            ]
            ax.bar(np.arange(len(cells)) + k * width, vals, width, label=m)
        ax.set_ylabel(key.upper())
        ax.set_ylim(0.4, 1.0)
        ax.grid(axis="y", alpha=0.3)
    axes[1].set_xticks(np.arange(len(cells)) + 0.4 - width / 2, [f"d={d}\n{r}" for d, r in cells])
    axes[1].legend(ncol=3, fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--d", type=int, nargs="+", default=[10, 20])
    ap.add_argument("--T", type=int, default=20_000)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--regimes", nargs="+", default=["flip", "gate", "none"])
    ap.add_argument("--no-d50", action="store_true", help="skip the d = 50 timing cell")
    ap.add_argument("--ablations", action="store_true")
    ap.add_argument("--sweep", action="store_true", help="gamma and N sensitivity (d = 20, flip)")
    ap.add_argument("--out", default="bench/results/distill")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs: list[dict] = []
    if args.sweep:
        for seed in range(args.seeds):
            for gamma in (0.1, 1.0, 5.0):
                jobs.append(
                    {
                        "d": 20,
                        "regime": "flip",
                        "seed": seed,
                        "T": args.T,
                        "runs_per_task": 30,
                        "gamma": gamma,
                    }
                )
            for N in (10, 20):
                jobs.append(
                    {"d": 20, "regime": "flip", "seed": seed, "T": args.T, "runs_per_task": N, "gamma": 1.0}
                )
        runs = out / "sweep.jsonl"
    else:
        for d in args.d:
            for regime in args.regimes:
                for seed in range(args.seeds):
                    jobs.append(
                        {
                            "d": d,
                            "regime": regime,
                            "seed": seed,
                            "T": args.T,
                            "runs_per_task": 30,
                            "gamma": 1.0,
                        }
                    )
        if not args.no_d50:
            jobs.append(
                {"d": 50, "regime": "flip", "seed": 0, "T": args.T, "runs_per_task": 30, "gamma": 1.0}
            )
        runs = out / "runs.jsonl"
    rows, done = load_done(runs)
    todo = [
        j
        for j in jobs
        if (j["d"], j["regime"], j["seed"], j["T"], j["runs_per_task"], j["gamma"]) not in done
    ]
    console.print(f"{len(jobs)} runs, {len(jobs) - len(todo)} already in {runs}")
    with Progress(console=console) as progress:
        bar = progress.add_task("distill bench", total=len(todo))
        for j in todo:
            progress.update(
                bar,
                description=f"d={j['d']} {j['regime']} seed={j['seed']} N={j['runs_per_task']} "
                f"gamma={j['gamma']}",
            )
            new = run_cell(
                j["d"], j["regime"], j["seed"], j["T"], args.ablations, j["runs_per_task"], j["gamma"]
            )
            with runs.open("a") as f:
                for r in new:
                    f.write(json.dumps(r) + "\n")
            rows.extend(new)
            progress.advance(bar)
    wanted = {(j["d"], j["regime"], j["seed"], j["T"], j["runs_per_task"], j["gamma"]) for j in jobs}
    rows = [r for r in rows if _cell_key(r) in wanted]
    group = ("d", "regime", "N", "gamma", "method") if args.sweep else ("d", "regime", "method")
    summary = summarize(rows, group)
    if args.sweep:
        for s in summary:
            s["regime"] = f"{s['regime']} N={s.pop('N')} g={s.pop('gamma')}"
    title = f"distillation benchmark (T={args.T}, mean over seeds)"
    table, md = render(summary, title)
    console.print(table)
    name = "sweep" if args.sweep else "table"
    (out / f"{name}.md").write_text(f"# {title}\n\n{md}\n")
    plot(summary, out / f"{name}.png")
    console.print(f"wrote {out / f'{name}.md'} and {out / f'{name}.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
