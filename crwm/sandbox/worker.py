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
import gc
import hashlib
import marshal
import math
import os
import resource
import select
import signal
import sys
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

import numpy as np

from crwm.sandbox import wire
from crwm.sandbox.contract import MAX_CODE_CHARS
from crwm.sandbox.restricted import compile_reward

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
    _exercise(validate=True, batch=1000)
    # Objects that exist now are never collected: a collection in a child would write to every one
    # of them and copy the pages a fork shares.
    gc.freeze()


def _exercise(validate: bool, batch: int = 4, stop: Callable[[], bool] = lambda: False) -> None:
    """Run sample rewards through the job code (trusted samples, in this process), until `stop()`."""
    from crwm.sandbox import jobs

    torch_code = (
        "import torch\nimport math\nfrom typing import Dict, Tuple\n"
        "def compute_reward(a: torch.Tensor, b: torch.Tensor)"
        " -> Tuple[torch.Tensor, Dict[str, torch.Tensor]]:\n"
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
    small = {"obs:a": rng.normal(size=(4, 3)), "obs:b": rng.normal(size=(4, 3))}
    large = {"obs:a": rng.normal(size=(batch, 3)), "obs:b": rng.normal(size=(batch, 3))}
    steps: list[tuple[dict[str, Any], dict[str, np.ndarray]]] = []
    for code in (torch_code, numpy_code):
        steps.append(({"op": "run", "code": code}, large))
        if validate:
            steps.append(({"op": "validate", "code": code, "targets": {"x": ["b"]}, "n_perturbations": 2}, small))
    if validate:
        steps.append(({"op": "run", "code": "def compute_reward(a):\n    return a.ctypes, {}\n"}, small))
        steps.append(({"op": "run", "code": "def compute_reward(a:\n"}, small))
    for meta, arrays in steps:
        if stop():
            return
        jobs.execute(meta, arrays)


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
READY = b"R"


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
        self.ready = False  # the child writes READY once it has warmed its copy-on-write pages

    def poll_ready(self, timeout: float | None = 0.0) -> bool:
        if not self.ready and select.select([self.reply_r], [], [], timeout)[0]:
            self.ready = os.read(self.reply_r, 1) == READY
        return self.ready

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
        # While idle, take the copy-on-write faults a request causes (~2,000 page copies, 20 ms
        # for a validation) off the request's clock, then say so; a request that arrives first wins.
        gc.disable()
        _exercise(validate=True, batch=1000, stop=lambda: bool(select.select([REQUEST_FD], [], [], 0)[0]))
        os.write(REPLY_FD, READY)
        meta, arrays = wire.read_frame(REQUEST_FD, None)
        t_request = time.perf_counter()
        _, extra = wire.read_frame(REQUEST_FD, None)
        from crwm.sandbox import jobs

        if "marshal" in extra and isinstance(meta.get("code"), str):
            jobs.PRECOMPILED[meta["code"]] = marshal.loads(extra["marshal"].tobytes())
        limits = meta.get("limits", {})
        cpu_s = max(1, math.ceil(float(meta.get("timeout_s", 10.0))) + 1)
        _limit_child(int(limits.get("memory_bytes", 1 << 30)), cpu_s, REPLY_FD + 1)
        t_limited = time.perf_counter()
        reply_meta, reply_arrays = jobs.execute(meta, arrays)
        reply_meta.setdefault("timings", {})["setup_ms"] = round((t_limited - t_request) * 1000, 3)
        reply_meta["timings"]["child_ms"] = round((time.perf_counter() - t_request) * 1000, 3)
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


def _sweep_namespace(keep: set[int]) -> None:
    """In a private pid namespace: kill every process but this worker, its ancestors and `keep`."""
    keep = keep | {1, os.getpid(), os.getppid()}
    for entry in os.listdir("/proc"):
        if entry.isdigit() and int(entry) not in keep:
            try:
                os.kill(int(entry), signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass


def handle(spare: _Spare, meta: dict[str, Any], frame: bytes) -> tuple[dict[str, Any] | None, bytes | None, float]:
    """Hand one request to a spare child; returns (error meta, None) or (None, reply frame), and ms."""
    timeout_s = float(meta.get("timeout_s", 10.0))
    started = time.monotonic()
    deadline = started + timeout_s
    reply: bytes | None = None
    error: dict[str, Any] | None = None
    try:
        wire.write_all(spare.request_w, frame, deadline)
        wire.write_all(spare.request_w, _precompiled_frame(meta.get("code")), deadline)
        if not spare.poll_ready(max(0.0, deadline - time.monotonic())):
            raise wire.WireError("timed out" if time.monotonic() >= deadline else "the child did not start")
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


_COMPILED: OrderedDict[str, bytes] = OrderedDict()
COMPILE_CACHE = 64


def _precompiled_frame(code: object) -> bytes:
    """The restricted-compiled code object for `code`, marshalled, from a small LRU cache.

    Compiling is most of a warm call's fixed cost and `run_reward` sees the same code many times.
    Only code that compiles cleanly is cached; a failure is left to the child to report.
    """
    if not isinstance(code, str) or len(code) > MAX_CODE_CHARS:
        return wire.encode({})
    key = hashlib.sha256(code.encode()).hexdigest()
    data = _COMPILED.get(key)
    if data is None:
        try:
            compiled, _ = compile_reward(code)
        except (RecursionError, MemoryError, ValueError, SyntaxError):
            compiled = None
        if compiled is None:
            return wire.encode({})
        data = marshal.dumps(compiled)
        _COMPILED[key] = data
        if len(_COMPILED) > COMPILE_CACHE:
            _COMPILED.popitem(last=False)
    _COMPILED.move_to_end(key)
    return wire.encode({}, {"marshal": np.frombuffer(data, dtype=np.uint8)})


def _kill(pid: int) -> None:
    for target in (lambda: os.killpg(pid, signal.SIGKILL), lambda: os.kill(pid, signal.SIGKILL)):
        try:
            target()
        except (ProcessLookupError, PermissionError):
            pass


SPARES = 2


class _Children:
    """The spare children waiting for requests and the used ones still dying.

    A used child is killed as soon as its reply is in, but reaped, swept after and replaced only
    while no request waits, so back-to-back requests do not pay for teardown and fork.
    """

    def __init__(self, devnull: int, pidns: bool) -> None:
        self.devnull, self.pidns = devnull, pidns
        self.spares: list[_Spare] = []
        self.dying: list[_Spare] = []
        self.swept = True

    def take(self) -> _Spare:
        """A warmed spare if there is one, else the oldest (still warming), else a fresh fork."""
        for i, spare in enumerate(self.spares):
            if spare.poll_ready():
                return self.spares.pop(i)
        return self.spares.pop(0) if self.spares else _Spare(self.devnull)

    def retire(self, child: _Spare) -> None:
        if child.pid:
            _kill(child.pid)
        child.close()
        self.dying.append(child)
        self.swept = False

    def housekeep(self, request_waiting: Callable[[float], bool]) -> None:
        """Reap, sweep and refill spares until a request arrives or nothing is left to do."""
        while True:
            self.dying = [c for c in self.dying if c.pid and not _reaped(c.pid)]
            if not self.dying and not self.swept:
                if self.pidns:
                    _sweep_namespace({c.pid for c in self.spares})
                self.swept = True
            if request_waiting(0.0):
                return
            if len(self.spares) < SPARES:
                self.spares.append(_Spare(self.devnull))
            elif self.dying:
                request_waiting(0.002)
            else:
                return


def _reaped(pid: int) -> bool:
    try:
        done, _ = os.waitpid(pid, os.WNOHANG)
    except ChildProcessError:
        return True
    return done == pid


def main() -> int:
    # No parent-death signal here: it fires when the *thread* that started us exits, and hosts start
    # workers from pool threads. The host's death closes our stdin instead, which ends the loop below.
    _warm_up()
    children = _Children(os.open(os.devnull, os.O_RDWR), os.environ.get("CRWM_SANDBOX_PIDNS") == "1")
    out = sys.stdout.fileno()

    def request_waiting(timeout: float) -> bool:
        return bool(select.select([0], [], [], timeout)[0])

    children.housekeep(request_waiting)
    wire.write_all(out, wire.encode({"ready": True, "pid": os.getpid(), "uid": os.getuid()}), None)
    while True:
        children.housekeep(request_waiting)
        try:
            meta, frame = wire.read_raw(0, None)
        except wire.WireError:
            return 0  # the host closed our stdin or died: nothing left to serve
        child = children.take()
        error, reply, _ = handle(child, meta, frame)
        try:
            wire.write_all(out, reply if reply is not None else wire.encode(error or {}), None)
        except wire.WireError:
            return 0
        finally:
            children.retire(child)


if __name__ == "__main__":
    sys.exit(main())
