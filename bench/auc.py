"""Benchmark of the offline AUC: 10,000 trajectories × 200 steps streamed, scored in the sandbox and AUC'd.

Prints the warm wall time of `evaluate_offline_auc` (goal ≤ 10 s) with its parts, the peak memory of
the streaming evaluation at two data sizes (bounded: it must not grow with the data), and the AUC step
timed against `sklearn.metrics.roc_auc_score` on the same R̄ in the same run.

    python bench/auc.py                     # 10,000 × 200
    python bench/auc.py --trajectories 2000 # quicker
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from crwm.dataset import OBS, PRESENT, SCHEMA_KEY, STEP_SCHEMA, VAR

REWARD = """
import numpy as np

def compute_reward(grip_pos, object_pos, goal_pos, object_velp):
    reach = -np.linalg.norm(grip_pos - object_pos, axis=-1)
    place = -np.linalg.norm(object_pos - goal_pos, axis=-1)
    speed = np.linalg.norm(object_velp, axis=-1)
    return 0.2 * reach + place + 0.01 * speed, {"reach": reach, "place": place, "speed": speed}
"""


def write_dataset(path: Path, n_traj: int, T: int, seed: int = 0, per_group: int = 500) -> None:
    """A FetchPush-like step table: successes drift the block to the goal, failures stall short of it."""
    rng = np.random.default_rng(seed)
    writer = None
    for start in range(0, n_traj, per_group):
        k = min(per_group, n_traj - start)
        ok = rng.random(k) < 0.5
        goal = rng.uniform(-0.15, 0.15, size=(k, 1, 3))
        obj0 = goal + rng.normal(0, 0.15, size=(k, 1, 3))
        reach = np.where(ok, 1.0, rng.uniform(0.3, 0.8, size=k))[:, None, None]
        frac = np.minimum(np.linspace(0, 1, T)[None, :, None] * 1.5, 1.0) * reach
        obj = obj0 + (goal - obj0) * frac + rng.normal(0, 0.004, size=(k, T, 3))
        grip = obj + rng.normal(0, 0.02, size=(k, T, 3))
        velp = np.diff(obj, axis=1, prepend=obj[:, :1])
        n = k * T
        cols = {
            "task": pa.array(["FetchPush-v4"] * n),
            "run_id": pa.array(np.repeat(np.where(ok, "scripted", "early_stop"), T)),
            "episode": pa.array(np.repeat(np.arange(start, start + k, dtype=np.int32), T)),
            "t": pa.array(np.tile(np.arange(T, dtype=np.int32), k)),
        }
        for name, x in (("grip_pos", grip), ("object_pos", obj), ("goal_pos", np.broadcast_to(goal, (k, T, 3))),
                        ("object_velp", velp)):
            cols[OBS + name] = pa.FixedSizeListArray.from_arrays(pa.array(np.ascontiguousarray(x).reshape(-1)), 3)
        dist = np.linalg.norm(obj - goal, axis=-1).reshape(-1)
        success = dist < 0.05
        cols[VAR + "object_goal_distance"] = pa.array(dist)
        cols[PRESENT + "object_goal_distance"] = pa.array(np.ones(n, bool))
        cols["score"] = pa.array(success.astype(np.float64))
        cols["success"] = pa.array(success)
        table = pa.table(cols).replace_schema_metadata({SCHEMA_KEY: STEP_SCHEMA})
        if writer is None:
            writer = pq.ParquetWriter(path, table.schema)
        writer.write_table(table)
    assert writer is not None
    writer.close()


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def memory_child(path: str, batch_steps: int) -> None:
    """Run in a fresh process: peak memory of one evaluation after the sandbox is warm.

    numpy allocations are traced by tracemalloc; Arrow's buffers live in its own pool, whose peak is read.
    """
    import tracemalloc

    from crwm.tools.auc import evaluate_offline_auc

    warm_dir = Path(tempfile.mkdtemp())
    write_dataset(warm_dir / "w.parquet", 20, 10)
    evaluate_offline_auc(REWARD, "w.parquet", allowed_roots=[warm_dir], n_bootstrap=10)
    arrow_before = pa.default_memory_pool().max_memory()
    tracemalloc.start()
    report = evaluate_offline_auc(REWARD, path, allowed_roots=["/"], batch_steps=batch_steps)
    numpy_peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    print(json.dumps({"numpy_peak_mb": numpy_peak / 2**20, "arrow_peak_mb": pa.default_memory_pool().max_memory()
                      / 2**20, "arrow_before_mb": arrow_before / 2**20, "rss_peak_mb": _peak_rss_mb(),
                      "steps": report.n_steps}))


def measure_memory(path: Path, batch_steps: int) -> dict:
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    out = subprocess.run([sys.executable, __file__, "--memory-child", str(path), "--batch-steps", str(batch_steps)],
                         capture_output=True, text=True, env=env, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trajectories", type=int, default=10_000)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--batch-steps", type=int, default=None)
    parser.add_argument("--data", type=Path, default=Path(tempfile.gettempdir()) / "crwm-bench-auc")
    parser.add_argument("--memory-child", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    from crwm.trajectories.source import DEFAULT_BATCH_STEPS

    batch_steps = args.batch_steps or DEFAULT_BATCH_STEPS
    if args.memory_child:
        memory_child(args.memory_child, batch_steps)
        return 0

    import torch

    torch.set_num_threads(1)
    from sklearn.metrics import roc_auc_score

    from crwm.offline.auc import rank_auc
    from crwm.tools.auc import evaluate_offline_auc

    args.data.mkdir(parents=True, exist_ok=True)
    n, T = args.trajectories, args.steps
    big, half, small = (args.data / f"push_{k}x{T}.parquet" for k in (n, n // 2, n // 10))
    for path, k in ((big, n), (half, n // 2), (small, n // 10)):
        if not path.exists():
            t0 = time.perf_counter()
            write_dataset(path, k, T)
            print(f"wrote {path} ({k} × {T} steps, {path.stat().st_size / 2**20:.0f} MiB) "
                  f"in {time.perf_counter() - t0:.1f} s")
    roots = [args.data]

    t0 = time.perf_counter()
    evaluate_offline_auc(REWARD, small.name, allowed_roots=roots, n_bootstrap=10, include_trajectories=False)
    cold = time.perf_counter() - t0
    walls, reports = [], []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        reports.append(evaluate_offline_auc(REWARD, big.name, allowed_roots=roots, batch_steps=batch_steps))
        walls.append(time.perf_counter() - t0)
    warm = statistics.median(walls)
    report = reports[walls.index(warm)] if warm in walls else reports[-1]

    means = np.array([t.mean_reward for t in report.trajectories])
    labels = np.array([t.success for t in report.trajectories])
    ours, peer = [], []
    for _ in range(21):
        t0 = time.perf_counter()
        a = rank_auc(means, labels)
        ours.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        b = roc_auc_score(labels, means)
        peer.append(time.perf_counter() - t0)
    assert abs(a - b) < 1e-12, (a, b)
    t_ours, t_peer = statistics.median(ours), statistics.median(peer)

    mem_big, mem_half = measure_memory(big, batch_steps), measure_memory(half, batch_steps)
    data_mb = report.n_steps * 12 * 8 / 2**20  # the four 3-vectors as float64, if held at once

    t = report.timings_s
    print(f"\nload average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; "
          f"{n} trajectories × {T} steps = {report.n_steps:,} steps, {report.n_success} successes / "
          f"{report.n_failure} failures, batch {batch_steps:,} steps, 1 torch thread")
    print(f"  evaluate_offline_auc warm: {warm:.2f} s (median of {args.repeats}: "
          f"{', '.join(f'{w:.2f}' for w in walls)}) — goal ≤ 10 s: {'met' if warm <= 10 else 'NOT met'}")
    print(f"    read + score in sandbox {t['score']:.2f} s ({report.n_steps / t['score'] / 1e6:.2f} M steps/s), "
          f"AUC {t['auc'] * 1e3:.2f} ms, bootstrap ×{report.n_bootstrap} for R̄ and 3 components "
          f"{t['bootstrap']:.2f} s, 3 component AUCs {t['components']:.2f} s (breakdown of the median run)")
    print(f"  cold first call (sandbox start + {n // 10 * T:,} steps): {cold:.2f} s")
    print(f"  AUC = {report.auc:.4f} [{report.ci_low:.4f}, {report.ci_high:.4f}]; components "
          + ", ".join(f"{c.name} {c.auc:.3f}" for c in report.components))
    print(f"  AUC step on the same {means.size} R̄: rank_auc {t_ours * 1e3:.3f} ms vs sklearn roc_auc_score "
          f"{t_peer * 1e3:.3f} ms → {t_peer / t_ours:.1f}× (same value {a:.6f})")
    for name, m, steps in (("all", mem_big, report.n_steps), ("half", mem_half, report.n_steps // 2)):
        print(f"  peak memory of one evaluation of {steps:,} steps ({name} data): numpy {m['numpy_peak_mb']:.0f} MiB"
              f" + Arrow pool {m['arrow_peak_mb']:.0f} MiB (process RSS peak {m['rss_peak_mb']:.0f} MiB)")
    peak_big = mem_big["numpy_peak_mb"] + mem_big["arrow_peak_mb"]
    peak_half = mem_half["numpy_peak_mb"] + mem_half["arrow_peak_mb"]
    print(f"  observations of all steps held at once would take {data_mb:.0f} MiB; the streaming peak is "
          f"{peak_big:.0f} MiB ({peak_big / data_mb:.2f}× that) and {peak_big / peak_half:.2f}× the peak on "
          "half the data (bounded: ≈1×)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
