"""The warm sandbox worker: imports numpy/torch/sympy once, then forks one limited child per request.

Run as `python -m crwm.sandbox.worker` (inside bubblewrap when available) by crwm.sandbox.host.
Requests and replies are wire frames on stdin/stdout. Each child closes every descriptor but its
reply pipe, lowers its limits (address space, CPU, file size 0, descriptors, processes; as root it
first drops to nobody when no user namespace is in the way) and is killed at the wall deadline;
the worker always reaps it, and inside a private pid namespace it also sweeps whatever the child
left behind, so no process outlives its request.
"""

from __future__ import annotations

import ctypes
import math
import os
import resource
import signal
import sys
import time
from typing import Any

import numpy as np

from crwm.sandbox import wire

REPLY_LIMIT_BYTES = 64 << 20
NOBODY = 65534
PR_SET_PDEATHSIG = 1
CHILD_FD = 3


def _die_with_parent() -> None:
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):
        pass


def _warm_up() -> None:
    """Import and exercise everything a child needs, so children never open files or load modules."""
    import torch

    torch.set_num_threads(1)
    torch.set_num_interop_threads(1)
    from crwm.sandbox import jobs

    torch_code = (
        "import torch\nimport math\nfrom typing import Dict, Tuple\n"
        "def compute_reward(a: torch.Tensor, b: torch.Tensor) -> Tuple[torch.Tensor, Dict[str, torch.Tensor]]:\n"
        "    d = torch.norm(a - b, p=2, dim=-1)\n"
        "    r = torch.exp(-d / 0.5) + torch.where(d < 0.1, torch.ones_like(d), torch.zeros_like(d))\n"
        "    r = r + 0.0 * torch.clamp(torch.linalg.norm(b, dim=-1), 0.0, 1.0) + math.sqrt(2.0) * 0\n"
        "    return r, {'d': d}\n"
    )
    numpy_code = (
        "import numpy as np\n"
        "def compute_reward(obs):\n"
        "    d = np.linalg.norm(obs['a'] - obs['b'], axis=-1)\n"
        "    x = np.zeros_like(d)\n"
        "    x[d > 1] += 1.0\n"
        "    return -d + 0.0 * np.tanh(obs['b'][:, 0]) + x, {'d': d}\n"
    )
    rng = np.random.default_rng(0)
    arrays = {"obs:a": rng.normal(size=(4, 3)), "obs:b": rng.normal(size=(4, 3))}
    for code in (torch_code, numpy_code):
        jobs.execute({"op": "run", "code": code}, arrays)
        jobs.execute({"op": "validate", "code": code, "targets": {"x": ["b"]}, "n_perturbations": 2}, arrays)
    jobs.execute({"op": "run", "code": "def compute_reward(a):\n    return a.ctypes, {}\n"}, arrays)
    jobs.execute({"op": "run", "code": "def compute_reward(a:\n"}, arrays)


def _limit_child(memory_bytes: int, cpu_s: int, max_fd: int) -> str:
    """Lower this process's limits; returns the uid it ends up with, for the report."""
    with open("/proc/self/statm") as f:
        current = int(f.read().split()[0]) * resource.getpagesize()
    resource.setrlimit(resource.RLIMIT_AS, (current + memory_bytes, current + memory_bytes))
    resource.setrlimit(resource.RLIMIT_CPU, (cpu_s, cpu_s + 1))
    resource.setrlimit(resource.RLIMIT_FSIZE, (0, 0))
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    resource.setrlimit(resource.RLIMIT_NPROC, (0, 0))
    if os.geteuid() == 0:
        try:
            os.setgroups([])
            os.setgid(NOBODY)
            os.setuid(NOBODY)
        except OSError:
            pass  # a user namespace that maps only root: the pid namespace sweep covers forks
    resource.setrlimit(resource.RLIMIT_NOFILE, (max_fd, max_fd))
    return str(os.getuid())


REQUEST_FD, REPLY_FD = 3, 4


class _Spare:
    """A child forked ahead of time, waiting for its one request, so the fork is off the critical path."""

    def __init__(self, devnull: int) -> None:
        req_r, self.request_w = os.pipe()
        self.reply_r, reply_w = os.pipe()
        self.pid = os.fork()
        if self.pid == 0:
            os.close(self.request_w)
            os.close(self.reply_r)
            _child(req_r, reply_w, devnull)
        os.close(req_r)
        os.close(reply_w)

    def close(self) -> None:
        for fd in (self.request_w, self.reply_r):
            try:
                os.close(fd)
            except OSError:
                pass


def _child(request_fd: int, reply_fd: int, devnull: int) -> None:
    """Runs in the forked child: wait for one request, limit itself, answer, exit. Never returns."""
    try:
        os.setpgid(0, 0)
        _die_with_parent()
        os.dup2(request_fd, REQUEST_FD)
        os.dup2(reply_fd, REPLY_FD)
        for fd in (0, 1, 2):
            os.dup2(devnull, fd)
        os.closerange(REPLY_FD + 1, 1 << 16)
        meta, arrays = wire.read_frame(REQUEST_FD, None)
        limits = meta.get("limits", {})
        cpu_s = max(1, math.ceil(float(meta.get("timeout_s", 10.0))) + 1)
        _limit_child(int(limits.get("memory_bytes", 1 << 30)), cpu_s, REPLY_FD + 1)
        from crwm.sandbox import jobs

        reply_meta, reply_arrays = jobs.execute(meta, arrays)
        try:
            data = wire.encode(reply_meta, reply_arrays)
        except (ValueError, TypeError) as e:
            data = wire.encode({"ok": False, "error": {"kind": "output", "message": f"reply not encodable: {e}"}})
        if len(data) > REPLY_LIMIT_BYTES:
            message = f"the reward's output is {len(data)} bytes, over {REPLY_LIMIT_BYTES}"
            fix = "Return one value per step for the total and each component."
            data = wire.encode({"ok": False, "error": {"kind": "limit", "message": message, "fix": fix}})
        wire.write_all(REPLY_FD, data, None)
    except BaseException as e:  # the child must end through os._exit, whatever happened
        try:
            kind = "limit" if isinstance(e, MemoryError) else "internal"
            error = {"kind": kind, "message": f"{type(e).__name__}: {str(e)[:500]}"}
            wire.write_all(REPLY_FD, wire.encode({"ok": False, "error": error}), None)
        except BaseException:
            pass
    finally:
        os._exit(0)


def _describe_death(status: int, timed_out: bool, timeout_s: float) -> dict[str, Any]:
    if timed_out:
        return {
            "kind": "timeout",
            "message": f"the reward did not finish within {timeout_s:g} s and was killed",
            "fix": "Remove unbounded loops; a reward must be a few array operations per batch.",
        }
    if os.WIFSIGNALED(status):
        sig = signal.Signals(os.WTERMSIG(status)).name
        why = {
            "SIGXCPU": "it used up its CPU-time limit",
            "SIGKILL": "it was killed (CPU or memory limit)",
            "SIGSEGV": "it crashed the interpreter (segmentation fault)",
        }.get(sig, f"it died of {sig}")
        return {
            "kind": "limit",
            "message": f"the reward process ended without a reply: {why}",
            "fix": "Keep the reward to bounded, vectorised array operations.",
        }
    return {
        "kind": "limit",
        "message": f"the reward process exited with status {os.WEXITSTATUS(status)} "
        "without a reply (likely a memory or descriptor limit)",
        "fix": "Use less memory per call.",
    }


def _sweep_namespace() -> None:
    """Inside a private pid namespace: kill every process that is not this worker or an ancestor."""
    keep = {1, os.getpid(), os.getppid()}
    for entry in os.listdir("/proc"):
        if entry.isdigit() and int(entry) not in keep:
            try:
                os.kill(int(entry), signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
    try:
        while os.waitpid(-1, os.WNOHANG)[0]:
            pass
    except ChildProcessError:
        pass


def handle(
    spare: _Spare, meta: dict[str, Any], frame: bytes
) -> tuple[dict[str, Any] | None, bytes | None, float]:
    """Hand one request to the spare child; returns (error meta, None) or (None, reply frame), and ms taken."""
    timeout_s = float(meta.get("timeout_s", 10.0))
    started = time.monotonic()
    deadline = started + timeout_s
    reply: bytes | None = None
    error: dict[str, Any] | None = None
    try:
        wire.write_all(spare.request_w, frame, deadline)
        _, reply = wire.read_raw(spare.reply_r, deadline, REPLY_LIMIT_BYTES + wire.MAX_HEADER_BYTES)
    except wire.WireError as e:
        if "exceeds the limit" in str(e):
            error = {"kind": "limit", "message": f"the reward's reply was too large ({e})"}
        else:
            _kill(spare.pid)
            _, status = os.waitpid(spare.pid, 0)
            spare.pid = 0
            error = _describe_death(status, "timed out" in str(e), timeout_s)
    return ({"ok": False, "error": error} if error else None), reply, (time.monotonic() - started) * 1000


def _kill(pid: int) -> None:
    for target in (lambda: os.killpg(pid, signal.SIGKILL), lambda: os.kill(pid, signal.SIGKILL)):
        try:
            target()
        except (ProcessLookupError, PermissionError):
            pass


def _finish(spare: _Spare, pidns: bool) -> None:
    """Kill and reap a used child (and, in a private pid namespace, anything it left behind)."""
    if spare.pid:
        _kill(spare.pid)
        os.waitpid(spare.pid, 0)
    spare.close()
    if pidns:
        _sweep_namespace()


def main() -> int:
    _die_with_parent()
    pidns = os.environ.get("CRWM_SANDBOX_PIDNS") == "1"
    _warm_up()
    devnull = os.open(os.devnull, os.O_RDWR)
    out = sys.stdout.fileno()
    spare = _Spare(devnull)
    wire.write_all(out, wire.encode({"ready": True, "pid": os.getpid(), "uid": os.getuid()}), None)
    while True:
        try:
            meta, frame = wire.read_raw(0, None)
        except wire.WireError:
            return 0  # the host closed our stdin or died: nothing left to serve
        error, reply, _ = handle(spare, meta, frame)
        try:
            wire.write_all(out, reply if reply is not None else wire.encode(error or {}), None)
        except wire.WireError:
            return 0
        finally:
            _finish(spare, pidns)
            spare = _Spare(devnull)


if __name__ == "__main__":
    sys.exit(main())
