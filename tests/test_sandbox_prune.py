"""The static zero-coefficient proof (sympy data-flow), exercised in-process."""

from __future__ import annotations

import ast

import pytest

from crwm.sandbox.contract import inputs_read
from crwm.sandbox.prune import static_dependence


def verdict(code: str, target: str = "v") -> tuple[str, str, list[int]]:
    tree = ast.parse(code)
    r = static_dependence(tree, inputs_read(tree), {"spurious": [target]})["spurious"]
    return r.verdict, r.reason, r.lines


def test_zero_weight_folds_away() -> None:
    code = (
        "import torch\n"
        "def compute_reward(a, v):\n"
        "    w_v = 0.0\n"
        "    pen = torch.norm(v, dim=-1)\n"
        "    total = torch.exp(-a.sum(-1)) + w_v * pen\n"
        "    return total, {'pen': pen}\n"
    )
    assert verdict(code)[0] == "independent"


def test_nonzero_weight_depends_and_names_the_line() -> None:
    code = (
        "import torch\ndef compute_reward(a, v):\n    pen = torch.norm(v, dim=-1)\n"
        "    return a.sum(-1) - 0.1 * pen, {}\n"
    )
    v, _, lines = verdict(code)
    assert v == "depends" and lines == [3]


def test_threshold_with_zero_gradient_still_depends() -> None:
    code = (
        "def compute_reward(a, v):\n    gate = (v.norm(dim=-1) > 5.0).float()\n"
        "    return a[:, 0] + gate, {}\n"
    )
    assert verdict(code)[0] == "depends"


def test_obs_dict_keys_are_symbols() -> None:
    code = (
        "import numpy as np\n"
        "def compute_reward(obs):\n"
        "    d = np.linalg.norm(obs['a'] - obs['b'], axis=-1)\n"
        "    vel = np.linalg.norm(obs.get('v'), axis=-1)\n"
        "    return -d + 0 * vel, {'d': d}\n"
    )
    assert verdict(code)[0] == "independent"
    assert verdict(code, "a")[0] == "depends"


def test_helper_is_inlined() -> None:
    code = (
        "import torch\nTEMP = 0.5\n"
        "def shaped(d, temp=TEMP):\n    return torch.exp(-d / temp)\n"
        "def compute_reward(a, v):\n    return shaped(a.sum(-1)) + shaped(v.sum(-1)) * 0.0, {}\n"
    )
    assert verdict(code)[0] == "independent"


def test_components_summed_from_the_dict() -> None:
    code = (
        "def compute_reward(a, v):\n"
        "    comps = {'a': a[:, 0], 'v': 0.0 * v[:, 0]}\n"
        "    return sum(comps.values()), comps\n"
    )
    assert verdict(code)[0] == "independent"


def test_unread_input_is_independent_even_with_branches() -> None:
    code = (
        "def compute_reward(a, v):\n    t = a[:, 0]\n    for i in range(3):\n"
        "        t = t * 2\n    return t, {}\n"
    )
    assert verdict(code)[0] == "independent"


@pytest.mark.parametrize(
    "body, why",
    [
        ("    t = a[:, 0] + 0 * v[:, 0]\n    if t.sum() > 0:\n        t = t + 1\n    return t, {}\n", "If"),
        ("    t = a[:, 0]\n    for i in range(2):\n        t = t + 0 * v[:, 0]\n    return t, {}\n", "For"),
        ("    i = int(v[0, 0])\n    return a[:, i], {}\n", "computed index"),
        ("    t = [x for x in v]\n    return a[:, 0], {}\n", "ListComp"),
        ("    t = a[:, 0]\n    u = t\n    t += 0 * v[:, 0]\n    return u, {}\n", "share memory"),
        ("    return undefined_helper(v), {}\n", "not defined"),
    ],
)
def test_fails_closed(body: str, why: str) -> None:
    v, reason, _ = verdict("def compute_reward(a, v):\n" + body)
    assert v == "unknown" and why in reason


def test_shape_only_uses_do_not_count() -> None:
    code = (
        "import torch\ndef compute_reward(a, v):\n"
        "    bonus = torch.zeros_like(v[:, 0])\n    n = v.shape[0]\n    return a[:, 0] + bonus + 0 * n, {}\n"
    )
    assert verdict(code)[0] == "independent"
