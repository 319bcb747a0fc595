"""Benchmark of the reward sandbox against unsandboxed `exec` of the same reward, in the same run.

Prints, for the sandbox and its peer:
  - cold start: a fresh worker's first answer (bubblewrap when installed, and rlimits only);
  - median warm validation (restricted compile, contract checks, sympy proof, 32 perturbations),
    back to back and with idle time between calls (how an agent calls it); goal <= 50 ms;
  - median warm reward over a batch of 1,000 steps (and 10,000); goal <= 20 ms.
The peer runs the same checks in this process on code compiled with plain `exec`, so each ratio is
what the isolation costs. Run: `python bench/sandbox.py [--repeats 30]`.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from crwm.sandbox import Sandbox
from crwm.sandbox.contract import check_output, sample_inputs
from crwm.sandbox.jobs import validate_job
from crwm.task import call_reward
from crwm.tools.validate import ValidationReport, validate_reward_code

REWARD = """
import torch
from typing import Tuple, Dict

@torch.jit.script
def compute_reward(grip_pos: torch.Tensor, object_pos: torch.Tensor, goal_pos: torch.Tensor,
                   object_velp: torch.Tensor) -> Tuple[torch.Tensor, Dict[str, torch.Tensor]]:
    dist_temp: float = 0.1
    reach_temp: float = 0.2
    d_goal = torch.norm(object_pos - goal_pos, p=2, dim=-1)
    d_hand = torch.norm(grip_pos - object_pos, p=2, dim=-1)
    r_goal = torch.exp(-d_goal / dist_temp)
    r_hand = torch.exp(-d_hand / reach_temp)
    vel_pen = torch.norm(object_velp, dim=-1)
    w_vel = 0.0
    total = 1.0 * r_goal + 0.5 * r_hand + w_vel * vel_pen
    return total, {"object_goal_distance": r_goal, "hand_object_distance": r_hand, "object_velocity": vel_pen}
"""
NAMES = ("grip_pos", "object_pos", "goal_pos", "object_velp")


def observations(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {k: rng.normal(size=(n, 3)) for k in NAMES}


def median_ms(fn: Callable[[], object], repeats: int, idle_s: float = 0.0) -> float:
    times = []
    for _ in range(repeats):
        if idle_s:
            time.sleep(idle_s)
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1000)
    return statistics.median(times)


def plain_reward() -> Callable[..., object]:
    """The peer: the same source compiled with plain exec and real modules, no restriction, no process.

    `@torch.jit.script` is dropped, as the sandbox treats it as the identity.
    """
    namespace: dict[str, object] = {"__name__": "reward_peer"}
    exec(compile(REWARD.replace("@torch.jit.script\n", ""), "<reward>", "exec"), namespace)
    return namespace["compute_reward"]  # type: ignore[return-value]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--out", type=Path, default=None, help="also write the numbers as JSON here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    results: dict[str, float | str] = {}

    obs8, obs1k, obs10k = observations(8), observations(1000), observations(10_000)
    fn = plain_reward()

    def peer_call(obs: dict[str, np.ndarray]) -> object:
        out = call_reward(fn, {k: torch.from_numpy(v.copy()) for k, v in obs.items()})
        return check_output(out, next(iter(obs.values())).shape[0])

    # cold start: a fresh worker until its first reward comes back
    for label, bwrap in (("bwrap", None), ("rlimits", False)):
        t0 = time.perf_counter()
        sb = Sandbox(bwrap=bwrap)
        sb.run(REWARD, obs8)
        results[f"cold_start_{label}_ms"] = (time.perf_counter() - t0) * 1000
        results[f"isolation_{label}"] = sb.isolation
        sb.close()
    t0 = time.perf_counter()
    peer_call(obs8)
    results["cold_start_peer_ms"] = (time.perf_counter() - t0) * 1000

    sandbox = Sandbox()

    reports: list[ValidationReport] = []

    def validate() -> ValidationReport:
        report = validate_reward_code(REWARD, spurious=["object_velp"], task="FetchPush-v4", sandbox=sandbox)
        reports.append(report)
        return report

    report = validate()
    assert report.ok and report.verdicts[0].verdict == "pruned", report
    # the peer runs the identical checks on the identical samples, in this process, without the sandbox
    samples = sample_inputs(report.input_shapes, batch=8)
    peer_arrays = {f"obs:{k}": v for k, v in samples.items()}
    peer_meta = {"code": REWARD, "targets": {"object_velp": ["object_velp"]}, "n_perturbations": 32}
    results["validate_warm_back_to_back_ms"] = median_ms(validate, args.repeats)
    reports.clear()
    results["validate_warm_idle_ms"] = median_ms(validate, args.repeats, idle_s=0.5)
    for phase in ("child", "compile", "contract", "static", "dynamic"):
        results[f"validate_idle_{phase}_ms"] = statistics.median(r.timings_ms[phase] for r in reports)
    results["validate_peer_in_process_ms"] = median_ms(lambda: validate_job(dict(peer_meta), peer_arrays), args.repeats)

    sandbox.run(REWARD, obs1k)
    results["batch_1000_ms"] = median_ms(lambda: sandbox.run(REWARD, obs1k), args.repeats)
    results["batch_1000_idle_ms"] = median_ms(lambda: sandbox.run(REWARD, obs1k), args.repeats, idle_s=0.5)
    results["batch_1000_peer_ms"] = median_ms(lambda: peer_call(obs1k), args.repeats)
    results["batch_10000_ms"] = median_ms(lambda: sandbox.run(REWARD, obs10k), args.repeats)
    results["batch_10000_peer_ms"] = median_ms(lambda: peer_call(obs10k), args.repeats)
    sandbox.close()

    def row(name: str, ours: str, peer: str | None, goal: float | None = None) -> None:
        a = float(results[ours])
        ratio = f"{a / float(results[peer]):8.1f}x" if peer else " " * 9
        verdict = "" if goal is None else f"  goal <= {goal:g} ms: {'met' if a <= goal else 'NOT met'}"
        peer_s = f"{float(results[peer]):9.2f}" if peer else " " * 9
        print(f"{name:44s} {a:9.2f} {peer_s} {ratio}{verdict}")

    print(f"isolation: {results['isolation_bwrap']} (default), {results['isolation_rlimits']} (bwrap=False)")
    print(f"{'':44s} {'sandbox':>9s} {'peer':>9s} {'ratio':>9s}   (ms, medians of {args.repeats})")
    row("cold start, bubblewrap (first reward back)", "cold_start_bwrap_ms", "cold_start_peer_ms")
    row("cold start, rlimits only", "cold_start_rlimits_ms", "cold_start_peer_ms")
    row("warm validation, idle between calls", "validate_warm_idle_ms", "validate_peer_in_process_ms", 50)
    row("warm validation, back to back", "validate_warm_back_to_back_ms", "validate_peer_in_process_ms", 50)
    row("reward on 1,000 steps, idle between calls", "batch_1000_idle_ms", "batch_1000_peer_ms", 20)
    row("reward on 1,000 steps, back to back", "batch_1000_ms", "batch_1000_peer_ms", 20)
    row("reward on 10,000 steps, back to back", "batch_10000_ms", "batch_10000_peer_ms")
    phases = ", ".join(
        f"{p} {float(results[f'validate_idle_{p}_ms']):.1f}" for p in ("compile", "contract", "static", "dynamic")
    )
    print(f"warm validation inside the sandbox child: {float(results['validate_idle_child_ms']):.1f} ms ({phases})")
    if args.out:
        args.out.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
