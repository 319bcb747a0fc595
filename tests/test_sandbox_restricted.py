"""Restricted compile and the allow-listed namespaces, exercised in-process (no worker)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from crwm.errors import SandboxError
from crwm.sandbox.restricted import compile_reward, load_reward

EUREKA = """
import torch
from typing import Tuple, Dict

@torch.jit.script
def compute_reward(object_pos: torch.Tensor,
                   goal_pos: torch.Tensor) -> Tuple[torch.Tensor, Dict[str, torch.Tensor]]:
    dist_temp: float = 0.1
    d = torch.norm(object_pos - goal_pos, p=2, dim=-1)
    r = torch.exp(-d / dist_temp)
    bonus = torch.zeros_like(r)
    bonus[d < 0.05] += 1.0
    total = r + bonus
    return total, {"object_goal_distance": r, "success_bonus": bonus}
"""


def test_eureka_style_code_passes_unchanged() -> None:
    fn = load_reward(EUREKA)
    obs = {
        "object_pos": torch.zeros(4, 3, dtype=torch.float64),
        "goal_pos": torch.ones(4, 3, dtype=torch.float64),
    }
    total, comps = fn(**obs)
    expected = np.exp(-np.sqrt(3) / 0.1)
    assert torch.allclose(total, torch.full((4,), expected, dtype=torch.float64))
    assert set(comps) == {"object_goal_distance", "success_bonus"}


def test_private_helper_names_and_module_constants_are_allowed() -> None:
    code = (
        "import numpy as np\nSCALE = 2.0\n\ndef _shaped(d):\n    return np.exp(-d / SCALE)\n\n"
        "def compute_reward(obs):\n    d = np.linalg.norm(obs['a'], axis=-1)\n"
        "    return _shaped(d), {'d': d}\n"
    )
    total, _ = load_reward(code)({"a": np.zeros((2, 3))})
    np.testing.assert_allclose(total, [1.0, 1.0])


@pytest.mark.parametrize(
    "body, match",
    [
        ("import os", "import of 'os'"),
        ("import numpy as np\nnp.ctypeslib", "numpy.ctypeslib"),
        ("from numpy import load", "numpy.load"),
        ("import numpy.ctypeslib", "import of 'numpy.ctypeslib'"),
        ("import torch\ntorch.load", "torch.load"),
        ("import torch\ntorch.os", "torch.os"),
        ("import torch\ntorch.from_file", "torch.from_file"),
        ("import numpy as np\nnp.lib", "numpy.lib"),
        ("import numpy as np\nnp.ndarray((3,))", "cannot be called"),
        ("import numpy as np\nnp.sum = None", "cannot be modified"),
    ],
)
def test_module_escape_routes_are_closed(body: str, match: str) -> None:
    code = body.replace("\n", "\n") + "\ndef compute_reward(x):\n    return x, {}\n"
    with pytest.raises((SandboxError, ImportError), match=match):
        load_reward(code)


@pytest.mark.parametrize(
    "expr, match",
    [
        ("x.ctypes", "ctypes"),
        ("x.tofile", "tofile"),
        ("x.view", "view"),
        ("x.base", "base"),
        ("'{0}'.format(x)", "format"),
        ("getattr(x, 'ctypes')", "ctypes"),
        ("torch.ones(2).data_ptr()", "data_ptr"),
        ("torch.ones(2).untyped_storage()", "untyped_storage"),
        ("torch.ones(2).as_strided((2,), (1,))", "as_strided"),
        ("torch.ones(2).set_()", "set_"),
        ("x.dtype.type", "type"),
    ],
)
def test_array_and_tensor_attributes_go_through_the_allow_list(expr: str, match: str) -> None:
    code = f"import torch\ndef compute_reward(x):\n    return {expr}, {{}}\n"
    fn = load_reward(code)
    with pytest.raises(SandboxError, match=match):
        fn(np.ones(3))


@pytest.mark.parametrize(
    "code, match",
    [
        ("def compute_reward(x):\n    return x.__class__, {}\n", "__class__"),
        ("def compute_reward(x):\n    return ().__class__.__bases__[0].__subclasses__(), {}\n", "__class__"),
        ("def compute_reward(x):\n    return f'{x.__class__}', {}\n", "__class__"),
        ("def compute_reward(x):\n    g = (i for i in x)\n    return g.gi_frame, {}\n", "gi_frame"),
        ("def compute_reward(x):\n    return (lambda: 0).__globals__, {}\n", "__globals__"),
        ("def compute_reward(x):\n    return __import__('os'), {}\n", "__import__"),
        ("def compute_reward(x):\n    return eval('1'), {}\n", "Eval"),
        ("def compute_reward(x):\n    _getattr_ = None\n    return x, {}\n", "_getattr_"),
        ("class A:\n    pass\ndef compute_reward(x):\n    return x, {}\n", "class"),
        ("def compute_reward(x)\n    return x\n", "syntax"),
        ("def reward(x):\n    return x, {}\n", "compute_reward"),
    ],
)
def test_compile_time_rejections_name_the_line(code: str, match: str) -> None:
    compiled, problems = compile_reward(code)
    assert compiled is None
    assert any(match in p.message for p in problems), problems
    assert all(p.fix for p in problems)


@pytest.mark.parametrize("name", ["open", "type", "globals", "vars", "exec", "compile", "input"])
def test_dangerous_builtins_are_absent(name: str) -> None:
    fn = load_reward(f"def compute_reward(x):\n    return {name}, {{}}\n")
    with pytest.raises(NameError):
        fn(1)


def test_augmented_item_assignment_is_rewritten() -> None:
    code = (
        "import numpy as np\ndef compute_reward(x):\n    y = np.zeros(3)\n    y[1] += 2.0\n"
        "    y[x > 0] *= 3\n    return y, {}\n"
    )
    total, _ = load_reward(code)(np.array([1.0, -1.0, 1.0]))
    np.testing.assert_allclose(total, [0.0, 2.0, 0.0])


def test_tensor_to_ignores_devices() -> None:
    code = "import torch\ndef compute_reward(x):\n    return x.to('cuda:0').to(torch.float32), {}\n"
    total, _ = load_reward(code)(torch.ones(2, dtype=torch.float64))
    assert total.dtype == torch.float32
