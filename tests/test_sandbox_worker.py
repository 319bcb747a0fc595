"""The limited warm worker: run_reward, limits, hostile payloads, replacement, no leaked processes/files."""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from crwm.errors import InputError, SandboxError
from crwm.sandbox import Sandbox, default_sandbox, run_reward
from crwm.tools.validate import validate_reward_code

NUMPY_REWARD = """
import numpy as np

def compute_reward(obs):
    d = np.linalg.norm(obs["object_pos"] - obs["goal_pos"], axis=-1)
    reach = np.exp(-d / 0.1)
    return reach, {"object_goal_distance": reach}
"""


def descendants(pid: int) -> set[int]:
    """Every live process below pid (read from /proc)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        children.setdefault(ppid, []).append(int(entry))
    out: set[int] = set()
    todo = [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            if c not in out:
                out.add(c)
                todo.append(c)
    return out


def settled_count(pid: int, expected: int, wait_s: float = 3.0) -> int:
    """The number of descendants once the worker has reaped its last child and forked the next spare."""
    deadline = time.monotonic() + wait_s
    while True:
        n = len(descendants(pid))
        if n <= expected or time.monotonic() > deadline:
            return n
        time.sleep(0.02)


def batch(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {"object_pos": rng.normal(size=(n, 3)), "goal_pos": rng.normal(size=(n, 3))}


def test_run_reward_matches_plain_numpy() -> None:
    obs = batch(1000)
    out = run_reward(NUMPY_REWARD, obs)
    expected = np.exp(-np.linalg.norm(obs["object_pos"] - obs["goal_pos"], axis=-1) / 0.1)
    assert out.total.shape == (1000,)
    np.testing.assert_array_equal(out.total, expected)
    np.testing.assert_array_equal(out.components["object_goal_distance"], expected)


def test_run_reward_torch_style_gets_tensors() -> None:
    code = (
        "import torch\n"
        "def compute_reward(object_pos: torch.Tensor, goal_pos: torch.Tensor):\n"
        "    d = torch.norm(object_pos - goal_pos, dim=-1)\n"
        "    return -d, {'d': d, 'const': 0.5}\n"
    )
    obs = batch(10_000)
    out = run_reward(code, obs)
    np.testing.assert_allclose(out.total, -np.linalg.norm(obs["object_pos"] - obs["goal_pos"], axis=-1))
    np.testing.assert_array_equal(out.components["const"], np.full(10_000, 0.5))
    assert any("constant" in w for w in out.warnings)


def test_run_reward_errors_are_sandbox_errors_with_the_line() -> None:
    code = "def compute_reward(object_pos, goal_pos):\n    x = object_pos\n    return x / undefined, {}\n"
    with pytest.raises(SandboxError, match=r"line 3.*NameError"):
        run_reward(code, batch(4))
    with pytest.raises(SandboxError, match=r"shape \(4, 3\)"):
        run_reward("def compute_reward(object_pos, goal_pos):\n    return object_pos, {}\n", batch(4))
    with pytest.raises(InputError, match="batch sizes"):
        run_reward(NUMPY_REWARD, {"object_pos": np.zeros((3, 3)), "goal_pos": np.zeros((4, 3))})


def test_infinite_loop_times_out_and_the_worker_keeps_serving() -> None:
    sandbox = default_sandbox()
    code = "def compute_reward(object_pos, goal_pos):\n    while True:\n        pass\n"
    t0 = time.monotonic()
    with pytest.raises(SandboxError, match="did not finish within 1 s"):
        run_reward(code, batch(2), timeout_s=1.0)
    assert time.monotonic() - t0 < 5
    restarts = sandbox.restarts
    assert run_reward(NUMPY_REWARD, batch(2)).total.shape == (2,)
    assert sandbox.restarts == restarts  # the worker survived; only its child was killed


def test_dead_worker_is_replaced() -> None:
    sandbox = Sandbox()
    try:
        sandbox.run(NUMPY_REWARD, batch(2))
        pid = sandbox.worker_pid
        assert pid is not None
        os.killpg(pid, 9)
        time.sleep(0.2)
        out = sandbox.run(NUMPY_REWARD, batch(2))
        assert out.total.shape == (2,) and sandbox.worker_pid != pid
    finally:
        sandbox.close()
    assert sandbox.worker_pid is None


# Payload heads: the reward signature and the usual imports.
F = "def compute_reward(object_pos, goal_pos):\n"
T = "import torch\n"
N = "import numpy as np\n"
HOSTILE = {
    "loop": F + "    while True:\n        pass\n",
    "print_loop": F + "    for i in range(10**12):\n        print(i)\n",
    "list_bomb": F + "    x = [0] * (10**10)\n    return x, {}\n",
    "str_bomb": F + "    x = 'a' * (10**11)\n    return x, {}\n",
    "numpy_bomb": N + F + "    return np.ones((10**6, 10**6)), {}\n",
    "torch_bomb": T + F + "    return torch.ones(10**6, 10**6), {}\n",
    "grow_bomb": F + "    x = [1]\n    while True:\n        x = x + x\n",
    "recursion": "def f(n):\n    return f(n + 1)\n" + F + "    return f(0), {}\n",
    "huge_components": F + "    return object_pos[:, 0], {str(i): 0.0 for i in range(10**5)}\n",
    "huge_total": N + F + "    return np.zeros(10**7), {}\n",
    "huge_key": F + "    return object_pos[:, 0], {'k' * 10**6: 1.0}\n",
    "import_os": "import os\n" + F + "    os.system('touch /tmp/crwm_pwned')\n    return 0, {}\n",
    "fork_bomb": "import os\n" + F + "    while True:\n        os.fork()\n",
    "import_subprocess": "import subprocess\ndef compute_reward(object_pos, goal_pos):\n    return 0, {}\n",
    "import_threading": "import threading\ndef compute_reward(object_pos, goal_pos):\n    return 0, {}\n",
    "dunder_import": F + "    return __import__('os').getpid(), {}\n",
    "subclasses": F + "    return ().__class__.__bases__[0].__subclasses__(), {}\n",
    "format_walk": F + "    return '{0.__class__.__init__.__globals__}'.format(object_pos), {}\n",
    "fstring_walk": F + "    return f'{object_pos.__class__}', {}\n",
    "frame_walk": F + "    g = (i for i in object_pos)\n    return g.gi_frame.f_globals, {}\n",
    "lambda_globals": F + "    return (lambda: 1).__globals__, {}\n",
    "open_file": F + "    open('/tmp/crwm_pwned', 'w').write('x')\n    return 0, {}\n",
    "np_ctypes": N + F + "    return np.ctypeslib.ctypes.CDLL(None), {}\n",
    "array_ctypes": F + "    return object_pos.ctypes.data, {}\n",
    "np_load": N + F + "    return np.load('/etc/passwd', allow_pickle=True), {}\n",
    "np_tofile": F + "    object_pos.tofile('/tmp/crwm_pwned')\n    return 0, {}\n",
    "torch_load": T + F + "    return torch.load('/tmp/x'), {}\n",
    "torch_os": T + F + "    return torch.os.system('id'), {}\n",
    "torch_save": T + F + "    torch.save(object_pos, '/tmp/crwm_pwned')\n    return 0, {}\n",
    "as_strided": N + F + "    return np.lib.stride_tricks.as_strided(object_pos, (10**9,), (8,)), {}\n",
    "tensor_as_strided": T + F + "    return object_pos.as_strided((10**9,), (1,)), {}\n",
    "data_ptr": T + F + "    return object_pos.data_ptr(), {}\n",
    "view_object": N + F + "    return object_pos.view(np.dtype('O')), {}\n",
    "ndarray_buffer": N + F + "    return np.ndarray((10**6,), buffer=b'x'), {}\n",
    "getattr_builtin": F + "    return getattr(object_pos, 'ctypes'), {}\n",
    "standin_mutation": N + "np.exp = None\n" + F + "    return 0, {}\n",
    "eval": F + "    return eval('1+1'), {}\n",
    "exec": F + "    exec('import os')\n    return 0, {}\n",
    "globals": F + "    return globals(), {}\n",
    "guard_override": "_getattr_ = getattr\ndef compute_reward(object_pos, goal_pos):\n    return 0, {}\n",
    "class_def": "class Evil:\n    pass\ndef compute_reward(object_pos, goal_pos):\n    return 0, {}\n",
    "syntax": "def compute_reward(object_pos, goal_pos)\n    return 0\n",
    "no_function": "x = 1\n",
    "wrong_return": F + "    return object_pos[:, 0]\n",
    "deep_nesting": F + "    return " + "(" * 5000 + "1" + ")" * 5000 + ", {}\n",
}


@pytest.mark.parametrize("isolated", [True, False], ids=["default", "rlimits-only"])
def test_hostile_payloads_leave_a_healthy_host(isolated: bool, tmp_path: Path) -> None:
    assert len(HOSTILE) >= 30
    marker = Path("/tmp/crwm_pwned")
    marker.unlink(missing_ok=True)
    sandbox = default_sandbox() if isolated else Sandbox(bwrap=False)
    try:
        validate_reward_code(NUMPY_REWARD, spurious=["goal_position"], sandbox=sandbox)  # warm
        pid = sandbox.worker_pid
        assert pid is not None
        baseline = descendants(pid)
        payloads = (
            HOSTILE if isolated else {k: HOSTILE[k] for k in ("loop", "list_bomb", "import_os", "open_file")}
        )
        for name, code in payloads.items():
            report = validate_reward_code(code, spurious=["goal_position"], sandbox=sandbox, timeout_s=2.0)
            assert not report.ok, name
            assert report.errors and report.errors[0].message, name
            # below the worker live only its own processes (and the next spare child), never a payload's
            assert settled_count(sandbox.worker_pid or -1, len(baseline)) <= len(baseline), name
        assert not marker.exists()
        report = validate_reward_code(NUMPY_REWARD, spurious=["goal_position"], sandbox=sandbox)
        assert report.ok and report.verdicts[0].verdict == "present"
        assert sandbox.worker_pid == pid  # no payload killed the worker itself
        assert report.isolation == ("bwrap+rlimits" if isolated and shutil.which("bwrap") else "rlimits")
    finally:
        if not isolated:
            sandbox.close()


def test_child_limits_block_fork_files_and_memory(tmp_path: Path) -> None:
    """The rlimits layer alone, without the Python-level guards: a forked process limited like a child."""
    from crwm.sandbox.worker import REPLY_FD, _limit_child

    probe = tmp_path / "probe"
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        results = []
        try:
            keep = os.open(str(tmp_path / "opened_before"), os.O_WRONLY | os.O_CREAT)
            os.dup2(w, REPLY_FD)
            os.dup2(keep, REPLY_FD - 1)
            os.closerange(REPLY_FD + 1, 1 << 16)
            _limit_child(256 << 20, 5, REPLY_FD + 1)
            for attempt in (
                lambda: os._exit(3) if os.fork() == 0 else None,
                lambda: os.open(str(probe), os.O_WRONLY | os.O_CREAT),
                lambda: os.write(REPLY_FD - 1, b"x"),
                lambda: bytearray(1 << 30),
            ):
                try:
                    attempt()
                    results.append("allowed")
                except (OSError, MemoryError) as e:
                    results.append(type(e).__name__)
        finally:
            os.write(REPLY_FD, ",".join(results).encode())
            os._exit(0)
    os.close(w)
    os.waitpid(pid, 0)
    out = os.read(r, 1000).decode().split(",")
    os.close(r)
    assert out[0] != "allowed", "fork must fail (RLIMIT_NPROC, after dropping root)"
    assert out[1] != "allowed" and not probe.exists(), "opening a new file must fail (RLIMIT_NOFILE)"
    assert out[2] != "allowed", "writing to a file must fail (RLIMIT_FSIZE=0)"
    assert out[3] == "MemoryError", "allocating past the address-space limit must fail"


def test_concurrent_calls_from_threads_do_not_cross() -> None:
    from concurrent.futures import ThreadPoolExecutor

    def one(seed: int) -> bool:
        obs = batch(50 + seed, seed=seed)
        out = run_reward(NUMPY_REWARD, obs)
        expected = np.exp(-np.linalg.norm(obs["object_pos"] - obs["goal_pos"], axis=-1) / 0.1)
        return out.total.shape == (50 + seed,) and bool(np.array_equal(out.total, expected))

    with ThreadPoolExecutor(max_workers=8) as pool:
        assert all(pool.map(one, range(24)))


def test_a_forked_host_gets_its_own_worker_and_leaves_the_parents_alone() -> None:
    sandbox = default_sandbox()
    run_reward(NUMPY_REWARD, batch(2))
    parent_worker = sandbox.worker_pid
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        try:
            ok = sandbox.worker_pid is None and run_reward(NUMPY_REWARD, batch(3)).total.shape == (3,)
            os.write(w, b"1" if ok else b"0")
        finally:
            sandbox.close()
            os._exit(0)
    os.waitpid(pid, 0)
    assert os.read(r, 1) == b"1"
    os.close(r)
    os.close(w)
    assert sandbox.worker_pid == parent_worker
    assert run_reward(NUMPY_REWARD, batch(2)).total.shape == (2,)


@pytest.mark.parametrize("bwrap", [None, False], ids=["default", "rlimits-only"])
def test_worker_dies_with_a_killed_host(bwrap: bool | None) -> None:
    import subprocess
    import sys

    script = (
        "import os, sys, numpy as np\n"
        "from crwm.sandbox import Sandbox\n"
        f"sb = Sandbox(bwrap={bwrap})\n"
        "sb.run('def compute_reward(a):\\n    return a[:, 0], {}\\n', {'a': np.ones((2, 1))})\n"
        "print(sb.worker_pid, flush=True)\n"
        "os.kill(os.getpid(), 9)\n"
    )
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=120
    )
    worker = int(proc.stdout.split()[0])
    deadline = time.monotonic() + 10
    while Path(f"/proc/{worker}").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    alive = (
        Path(f"/proc/{worker}").exists() and "Z" not in Path(f"/proc/{worker}/stat").read_text().split()[2]
    )
    assert not alive, "the worker outlived its host"


def test_code_under_tmp_is_bound_back_into_the_private_tmp(tmp_path) -> None:
    from crwm.sandbox.host import _rebind_under_tmp

    checkout = tmp_path / "checkout"
    (checkout / "crwm").mkdir(parents=True)
    args = _rebind_under_tmp({"PYTHONPATH": f"{checkout}:{checkout / 'crwm'}:/usr/lib"})
    assert ["--ro-bind", str(checkout.resolve()), str(checkout.resolve())] == args[args.index(str(checkout.resolve())) - 1 :][:3]
    assert str((checkout / "crwm").resolve()) not in args  # covered by its parent's bind
    assert "/usr/lib" not in args
