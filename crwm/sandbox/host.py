"""The caller's side of the sandbox: start the warm worker (in bubblewrap if present), talk to it, replace it.

`Sandbox` owns one worker process. Every request has a deadline; a worker that misses it, dies or
garbles a frame is killed with its whole process group and a fresh one starts on the next call,
so the caller never hangs and never inherits a broken worker. `run_reward` uses a process-wide
default `Sandbox`, created on first use and closed at exit.
"""

from __future__ import annotations

import atexit
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import weakref
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from crwm.errors import InputError, SandboxError
from crwm.sandbox import wire

Isolation = Literal["bwrap+rlimits", "rlimits"]
BWRAP_ARGS = (
    "--ro-bind",
    "/",
    "/",
    "--dev",
    "/dev",
    "--proc",
    "/proc",
    "--tmpfs",
    "/tmp",
    "--unshare-all",
    "--new-session",
    "--cap-drop",
    "ALL",
)
REPLY_MARGIN_S = 5.0
_LIVE: weakref.WeakSet[Sandbox] = weakref.WeakSet()


@dataclass
class RewardOutput:
    """A reward evaluated on a batch: `total` shape (batch,), each component shape (batch,), float64."""

    total: np.ndarray
    components: dict[str, np.ndarray]
    warnings: list[str] = field(default_factory=list)


class _Worker:
    """One started worker process and its pipes."""

    def __init__(self, command: list[str], env: dict[str, str], isolation: Isolation) -> None:
        self.isolation = isolation
        self.stderr = tempfile.TemporaryFile()
        self.proc = subprocess.Popen(
            command,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self.stderr,
            env=env,
            cwd="/",
            start_new_session=True,
            close_fds=True,
        )
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.stdin = self.proc.stdin.fileno()
        self.stdout = self.proc.stdout.fileno()
        os.set_blocking(self.stdin, False)
        self.ready: dict[str, Any] | None = None
        self.started = time.monotonic()

    def wait_ready(self, timeout_s: float) -> dict[str, Any]:
        if self.ready is None:
            meta, _ = wire.read_frame(self.stdout, self.started + timeout_s)
            if not meta.get("ready"):
                raise wire.WireError(f"unexpected first frame {meta!r}")
            self.ready = meta
        return self.ready

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stderr_tail(self) -> str:
        try:
            self.stderr.seek(0)
            return self.stderr.read()[-2000:].decode(errors="replace").strip()
        except (OSError, ValueError):
            return ""

    def kill(self) -> None:
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        try:
            self.proc.kill()
        except ProcessLookupError:
            pass
        self.proc.wait()
        for f in (self.proc.stdin, self.proc.stdout, self.stderr):
            try:
                f.close()  # type: ignore[union-attr]
            except (OSError, AttributeError):
                pass


class Sandbox:
    """A warm, limited worker for reward code.

    memory_mb: address space a request may add on top of the worker's own size.
    bwrap: use bubblewrap (None = when the `bwrap` binary exists and starts).
    start_timeout_s: how long a cold worker may take to import numpy, torch and sympy.
    """

    def __init__(self, memory_mb: int = 1024, bwrap: bool | None = None, start_timeout_s: float = 120.0) -> None:
        if memory_mb < 64:
            raise InputError(f"memory_mb={memory_mb} is too small for numpy and torch; give at least 64.")
        self.memory_bytes = int(memory_mb) << 20
        self.want_bwrap = bwrap
        self.start_timeout_s = start_timeout_s
        self.isolation_note = ""
        self._worker: _Worker | None = None
        self._lock = threading.Lock()
        self.restarts = 0
        self._bwrap_broken = False
        _LIVE.add(self)

    @property
    def isolation(self) -> Isolation:
        """ "bwrap+rlimits" once a bubblewrapped worker is running, else "rlimits"."""
        with self._lock:
            self._ensure()
            assert self._worker is not None
            return self._worker.isolation

    @property
    def worker_pid(self) -> int | None:
        """The host pid of the worker process (bwrap's pid when bubblewrapped), or None if none runs."""
        w = self._worker
        return w.proc.pid if w is not None and w.alive() else None

    def start(self) -> None:
        """Start the worker without waiting for it (the first request waits)."""
        with self._lock:
            if self._worker is None or not self._worker.alive():
                self._worker = self._spawn()

    def close(self) -> None:
        """Kill the worker and everything below it."""
        with self._lock:
            if self._worker is not None:
                self._worker.kill()
                self._worker = None

    def __enter__(self) -> Sandbox:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _spawn(self) -> _Worker:
        command = [sys.executable, "-m", "crwm.sandbox.worker"]
        env = _worker_env()
        bwrap = shutil.which("bwrap")
        if self.want_bwrap is False or bwrap is None or self._bwrap_broken:
            if self.want_bwrap and bwrap is None:
                raise SandboxError("bwrap=True but the `bwrap` binary is not on PATH; install bubblewrap.")
            if not self._bwrap_broken:
                self.isolation_note = "bubblewrap disabled" if self.want_bwrap is False else "bwrap not installed"
            return _Worker(command, env, "rlimits")
        return _Worker(
            [bwrap, *BWRAP_ARGS, *_rebind_under_tmp(env), "--", *command],
            env | {"CRWM_SANDBOX_PIDNS": "1"},
            "bwrap+rlimits",
        )

    def _ensure(self) -> None:
        """A ready worker, starting one (falling back from bubblewrap if it cannot start) when needed."""
        if self._worker is not None and not self._worker.alive():
            self._worker.kill()
            self._worker = None
            self.restarts += 1
        if self._worker is None:
            self._worker = self._spawn()
        try:
            self._worker.wait_ready(self.start_timeout_s)
        except wire.WireError as e:
            detail = self._worker.stderr_tail()
            failed = self._worker
            failed.kill()
            self._worker = None
            if failed.isolation == "bwrap+rlimits" and self.want_bwrap is None:
                self._bwrap_broken = True
                note = f"bubblewrap failed to start ({e}; {detail[-300:]}); using rlimits only"
                self._ensure()
                self.isolation_note = note
                return
            raise SandboxError(f"the sandbox worker did not start ({e}). Its stderr: {detail or '(empty)'}") from None

    def request(
        self, meta: dict[str, Any], arrays: Mapping[str, np.ndarray], timeout_s: float
    ) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """Send one request and return the reply; the worker is replaced if it does not answer in time."""
        if not (0 < timeout_s <= 3600):
            raise InputError(f"timeout_s={timeout_s} must be in (0, 3600] seconds.")
        frame = wire.encode(
            meta | {"timeout_s": float(timeout_s), "limits": {"memory_bytes": self.memory_bytes}},
            dict(arrays),
        )
        with self._lock:
            self._ensure()
            w = self._worker
            assert w is not None
            deadline = time.monotonic() + timeout_s + REPLY_MARGIN_S
            started = time.perf_counter()
            try:
                wire.write_all(w.stdin, frame, deadline)
                reply = wire.read_frame(w.stdout, deadline, wire.MAX_HEADER_BYTES + (256 << 20))
                reply[0]["worker_ms"] = round((time.perf_counter() - started) * 1000, 3)
            except wire.WireError as e:
                w.kill()
                self._worker = None
                self.restarts += 1
                raise SandboxError(
                    f"the sandbox worker failed during the call ({e}); it was replaced, so the next call "
                    "starts a fresh worker."
                ) from None
            return reply

    def run(self, code: str, observations: Mapping[str, Any], timeout_s: float = 10.0) -> RewardOutput:
        """Evaluate `compute_reward` on a batch of observations inside the sandbox."""
        arrays = observation_arrays(observations)
        meta, out = self.request({"op": "run", "code": code}, arrays, timeout_s)
        if not meta.get("ok"):
            raise SandboxError(describe_error(meta.get("error", {})))
        components = {name: out[f"component:{name}"] for name in meta["components"]}
        return RewardOutput(out["total"], components, list(meta.get("warnings", [])))


def observation_arrays(observations: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """Observations as numeric arrays sharing one leading batch dimension, keyed for the wire."""
    if not isinstance(observations, Mapping) or not observations:
        raise InputError("observations must be a non-empty dict {name: array with a leading batch dimension}.")
    arrays: dict[str, np.ndarray] = {}
    for name, value in observations.items():
        if not isinstance(name, str) or not name.isidentifier():
            raise InputError(f"observation name {name!r} is not a Python identifier; rename it.")
        if hasattr(value, "detach") and hasattr(value, "cpu"):
            value = value.detach().cpu().numpy()
        a = np.asarray(value)
        if a.dtype.name not in wire.DTYPES:
            try:
                a = a.astype(np.float64)
            except (TypeError, ValueError):
                raise InputError(f"observation {name!r} has dtype {a.dtype}; give numeric arrays.") from None
        if a.ndim == 0:
            raise InputError(
                f"observation {name!r} is a scalar; give it a leading batch dimension, shape (batch, ...)."
            )
        arrays[wire.OBS_PREFIX + name] = a
    sizes = {a.shape[0] for a in arrays.values()}
    if len(sizes) != 1:
        raise InputError(
            f"observations have different batch sizes {sorted(sizes)}; give every array the same first dimension."
        )
    return arrays


def describe_error(error: Mapping[str, Any]) -> str:
    line = error.get("line")
    where = f" (line {line})" if line else ""
    fix = error.get("fix") or ""
    kind = error.get("kind", "error")
    return f"reward code {kind} error{where}: {error.get('message', 'unknown failure')}" + (f" {fix}" if fix else "")


def _rebind_under_tmp(env: dict[str, str]) -> list[str]:
    """Read-only binds for the interpreter, environment and code that live under /tmp.

    The worker gets a private, empty /tmp; a checkout or virtual environment under /tmp (as in a
    CI clone) would vanish with it and the worker could not start.
    """
    tmp = Path("/tmp")
    wanted = [Path(sys.prefix), Path(sys.executable).resolve().parent, *map(Path, env["PYTHONPATH"].split(os.pathsep))]
    wanted += [Path(p) for p in sys.path if p]
    keep: list[Path] = []
    for p in sorted({w.resolve() for w in wanted if w.exists()}, key=lambda q: len(q.parts)):
        if tmp in p.parents and not any(k in p.parents for k in keep):
            keep.append(p)
    return [arg for p in keep for arg in ("--ro-bind", str(p), str(p))]


def _worker_env() -> dict[str, str]:
    root = str(Path(__file__).resolve().parents[2])
    path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH", "")) if p)
    env = {
        "PATH": os.environ.get("PATH", "/usr/bin:/bin"),
        "PYTHONPATH": path,
        "PYTHONDONTWRITEBYTECODE": "1",
        "HOME": "/tmp",
        "LANG": "C.UTF-8",
    }
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
        env[var] = "1"
    return env


_default: Sandbox | None = None
_default_lock = threading.Lock()


def default_sandbox() -> Sandbox:
    """The process-wide Sandbox, created on first use."""
    global _default
    with _default_lock:
        if _default is None:
            _default = Sandbox()
        return _default


def run_reward(code: str, observations: Mapping[str, Any], timeout_s: float = 10.0) -> RewardOutput:
    """Run `compute_reward` from `code` on a batch in the default sandbox; raises SandboxError on failure."""
    return default_sandbox().run(code, observations, timeout_s)


@atexit.register
def _close_all() -> None:
    for sandbox in list(_LIVE):
        sandbox.close()


def _forget_after_fork() -> None:
    """In a forked copy of the host (multiprocessing, vector envs) the workers belong to the parent.

    The copy must neither talk on the parent's pipes nor kill the parent's workers at exit, and a
    lock held by another thread at fork time would never be released: start clean.
    """
    global _default_lock
    _default_lock = threading.Lock()
    for sandbox in list(_LIVE):
        sandbox._lock = threading.Lock()
        sandbox._worker = None


os.register_at_fork(after_in_child=_forget_after_fork)
