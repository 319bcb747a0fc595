"""Collection throughput: raw env steps/s and PPO steps/s per task, adapter vs bare gymnasium, 1 and 2 workers.

The peer is measured in the same run: the bare gymnasium env (random actions) and plain SB3 PPO
on it with the same hyper-parameters; the ratio adapter/bare is the wrapper's cost (privileged
observations, components, score). With 2 workers both run as 2 concurrent processes and the
throughput is summed over them.

    python bench/collect.py [--tasks Reacher-v5,FetchPush-v4] [--raw-steps 1000] [--ppo-steps 2048]
                            [--repeat 3] [--ppo-repeat 1] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

from rich.console import Console
from rich.table import Table


def _bare_env(task_id: str):
    import gymnasium as gym

    from crwm.envs import get_adapter

    adapter = get_adapter(task_id)
    if adapter.env_id.startswith("Fetch"):
        import gymnasium_robotics

        gym.register_envs(gymnasium_robotics)
        return gym.wrappers.FlattenObservation(gym.make(adapter.env_id, reward_type="dense"))
    return gym.make(adapter.env_id)


def _wrapped_env(task_id: str):
    from crwm.envs import get_adapter

    adapter = get_adapter(task_id)
    return adapter.make_env(weights={c: 0.5 for c in adapter.spec.components})


def raw_steps(task_id: str, kind: str, steps: int) -> tuple[int, float, float]:
    """Random-action steps; returns (steps, start, end) of the timed loop."""
    env = _bare_env(task_id) if kind == "bare" else _wrapped_env(task_id)
    env.reset(seed=0)
    env.action_space.seed(0)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    return steps, start, time.perf_counter()


def ppo_steps(task_id: str, kind: str, steps: int) -> tuple[int, float, float]:
    """PPO training steps with the task's config; returns (steps, start, end) of `learn`."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor, VecNormalize

    from crwm.rl.config import load_task_config

    torch.set_num_threads(1)
    config = load_task_config(task_id)
    make = _bare_env if kind == "bare" else _wrapped_env
    venv = VecNormalize(VecMonitor(DummyVecEnv([lambda: make(task_id) for _ in range(config.n_envs)])))
    ppo = dict(config.ppo)
    net_arch = ppo.pop("net_arch")
    model = PPO("MlpPolicy", venv, seed=0, device="cpu", policy_kwargs={"net_arch": net_arch}, **ppo)
    start = time.perf_counter()
    model.learn(total_timesteps=steps)
    return int(model.num_timesteps), start, time.perf_counter()


def throughput(fn, task_id: str, kind: str, steps: int, workers: int) -> float:
    with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
        results = list(pool.map(fn, [task_id] * workers, [kind] * workers, [steps] * workers))
    total = sum(r[0] for r in results)
    return total / (max(r[2] for r in results) - min(r[1] for r in results))


def main() -> None:
    from crwm.envs import adapter_ids

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default=",".join(adapter_ids()))
    parser.add_argument("--raw-steps", type=int, default=1000)
    parser.add_argument("--ppo-steps", type=int, default=2048)
    parser.add_argument("--workers", default="1,2")
    parser.add_argument("--repeat", type=int, default=3, help="alternating tries of the raw-step measurement")
    parser.add_argument("--ppo-repeat", type=int, default=1, help="alternating tries of the PPO measurement")
    parser.add_argument("--json", default=None, help="also write the numbers to this file")
    args = parser.parse_args()
    rows = []
    table = Table(title="collection throughput (steps/s; ratio = adapter / bare)")
    for col in ("task", "workers", "raw bare", "raw adapter", "ratio", "PPO bare", "PPO adapter", "ratio"):
        table.add_column(col, justify="left" if col == "task" else "right")
    for task_id in args.tasks.split(","):
        for workers in [int(w) for w in args.workers.split(",")]:
            r: dict = {"task": task_id, "workers": workers}
            # Alternate peer and adapter and keep each one's best: the machine is shared, and the best
            # of a few alternating tries is the least disturbed measurement of both.
            for _ in range(args.repeat):
                for kind in ("bare", "adapter"):
                    raw = throughput(raw_steps, task_id, kind, args.raw_steps, workers)
                    r[f"raw_{kind}"] = max(r.get(f"raw_{kind}", 0.0), raw)
            for _ in range(args.ppo_repeat):
                for kind in ("bare", "adapter"):
                    ppo = throughput(ppo_steps, task_id, kind, args.ppo_steps, workers)
                    r[f"ppo_{kind}"] = max(r.get(f"ppo_{kind}", 0.0), ppo)
            rows.append(r)
            table.add_row(
                task_id,
                str(workers),
                f"{r['raw_bare']:,.0f}",
                f"{r['raw_adapter']:,.0f}",
                f"{r['raw_adapter'] / r['raw_bare']:.2f}",
                f"{r['ppo_bare']:,.0f}",
                f"{r['ppo_adapter']:,.0f}",
                f"{r['ppo_adapter'] / r['ppo_bare']:.2f}",
            )
            print(json.dumps(r), flush=True)
    Console(width=140).print(table)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
