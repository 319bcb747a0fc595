"""Allow-listed stand-ins for numpy, torch, math and typing, and the attribute guard for arrays and tensors.

Restricted code never sees a real module: `import numpy as np` binds a `StandIn` that holds only
pure array functions. The raw modules reach `ctypes`, `os`, pickle (`load`) and raw memory
(`as_strided`, `data_ptr`), so everything not listed here is absent, and attribute access on the
objects those functions return is checked against per-type allow-lists (`guarded_getattr`).
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np
import torch

from crwm.errors import SandboxError


class SandboxViolation(SandboxError):
    """Restricted code reached for something outside the allow-lists."""


class StandIn:
    """A module-like namespace holding only allow-listed names; nothing else exists on it."""

    def __init__(self, name: str, members: dict[str, Any]) -> None:
        self.__dict__.update(members)
        object.__setattr__(self, "_StandIn__name", name)

    def __setattr__(self, key: str, value: Any) -> None:
        raise SandboxViolation(f"{self.__name} is read-only inside reward code; assign to a local name instead.")

    def __getattr__(self, key: str) -> Any:
        raise SandboxViolation(
            f"{self.__name}.{key} is not available in reward code; use pure array functions "
            f"(e.g. {self.__name}.sum, {self.__name}.where) instead."
        )

    def __repr__(self) -> str:
        return f"<allow-listed {self.__name}>"


class _AliasMeta(type):
    def __instancecheck__(cls, obj: object) -> bool:
        return isinstance(obj, cls._real)  # type: ignore[attr-defined]

    def __getitem__(cls, item: object) -> type:
        return cls

    def __call__(cls, *args: object, **kwargs: object) -> Any:
        # Constructors of these types accept raw buffers, offsets and strides.
        raise SandboxViolation(
            f"{cls.__name__}(...) cannot be called in reward code; build arrays with array/tensor/zeros/ones instead."
        )


def _alias_type(name: str, real: type) -> type:
    """A stand-in type that works with `isinstance` and in annotations but cannot be constructed."""
    return _AliasMeta(name, (), {"_real": real})


class _Annotation:
    """`typing` names (Tuple, Dict, ...): subscriptable, usable in annotations, nothing else."""

    def __init__(self, name: str) -> None:
        self.name = name

    def __getitem__(self, item: object) -> _Annotation:
        return self

    def __repr__(self) -> str:
        return f"typing.{self.name}"


def _identity_decorator(fn: Any = None, *args: object, **kwargs: object) -> Any:
    """`torch.jit.script` and friends: compilation is irrelevant for the sandbox, so they are the identity."""
    if callable(fn):
        return fn
    return lambda f: f


def _pick(module: Any, names: Iterable[str]) -> dict[str, Any]:
    return {n: getattr(module, n) for n in names if hasattr(module, n)}


NUMPY_FUNCTIONS = """
abs absolute add all allclose amax amin any arange arccos arccosh arcsin arcsinh arctan arctan2
arctanh argmax argmin argsort around array array_equal asarray atleast_1d atleast_2d average
broadcast_arrays broadcast_to ceil clip concatenate copy cos cosh cross cumprod cumsum deg2rad
degrees diag diff divide dot einsum equal exp exp2 expand_dims expm1 eye fabs flip floor
floor_divide fmax fmin fmod full full_like greater greater_equal heaviside hstack hypot inner
isclose isfinite isinf isnan linspace log log10 log1p log2 logaddexp logical_and logical_not
logical_or logical_xor matmul max maximum mean median min minimum mod moveaxis multiply nan_to_num
nanmax nanmean nanmin nansum negative not_equal ones ones_like outer percentile power prod ptp
rad2deg radians reciprocal remainder repeat reshape rint round sign sin sinc sinh sort sqrt square
squeeze stack std subtract sum swapaxes take take_along_axis tan tanh tensordot tile trace transpose
trunc unique var vstack where zeros zeros_like errstate float16 float32 float64 int8 int16 int32
int64 uint8 bool_ pi e inf nan newaxis euler_gamma
""".split()
NUMPY_LINALG = "norm det inv pinv solve eig eigh eigvals svd cross matrix_rank".split()

TORCH_FUNCTIONS = """
abs absolute acos acosh add addcmul all allclose amax amin any arange arccos arcsin arctan arctan2
argmax argmin argsort asin asinh atan atan2 atanh bmm broadcast_tensors broadcast_to cat cdist ceil
chunk clamp clamp_max clamp_min clip clone concat concatenate cos cosh cosine_similarity
count_nonzero cross cumprod cumsum deg2rad diag diff dist div divide dot einsum eq equal exp exp2
expm1 eye flatten flip floor floor_divide fmod full full_like gather ge gt heaviside hypot
index_select isclose isfinite isinf isnan is_tensor le lerp linspace log log10 log1p log2 logaddexp
logical_and logical_not logical_or logical_xor logsumexp lt masked_fill matmul max maximum mean
median min minimum mm mul multiply nan_to_num nanmean nansum ne neg negative norm not_equal numel
ones ones_like outer permute pow prod rad2deg reciprocal relu remainder repeat_interleave reshape
round rsqrt sigmoid sign sin sinh softmax sort split sqrt square squeeze stack std sub subtract sum
t take tan tanh tensor as_tensor tile topk transpose tril triu trunc unbind unsqueeze var vstack
hstack where zeros zeros_like no_grad float16 float32 float64 float double half int int8 int16 int32
int64 long bool uint8 pi e inf nan
""".split()
TORCH_LINALG = "norm vector_norm matrix_norm det inv cross solve".split()
TORCH_FUNCTIONAL = """
relu leaky_relu elu gelu silu softplus softsign sigmoid tanh hardtanh softmax log_softmax normalize
cosine_similarity pairwise_distance mse_loss l1_loss smooth_l1_loss huber_loss pad one_hot
""".split()

MATH_NAMES = [n for n in dir(math) if not n.startswith("_")]
TYPING_NAMES = """
Any Callable Dict List Mapping MutableMapping Optional Sequence Set Tuple Union Iterable Iterator
FrozenSet
""".split()


def _numpy_standin() -> StandIn:
    members = _pick(np, NUMPY_FUNCTIONS)
    members["linalg"] = StandIn("numpy.linalg", _pick(np.linalg, NUMPY_LINALG))
    members["ndarray"] = _alias_type("ndarray", np.ndarray)
    members["generic"] = _alias_type("generic", np.generic)
    members["floating"] = _alias_type("floating", np.floating)
    return StandIn("numpy", members)


def _torch_standin() -> StandIn:
    members = _pick(torch, TORCH_FUNCTIONS)
    members["Tensor"] = _alias_type("Tensor", torch.Tensor)
    members["device"] = _device
    members["linalg"] = StandIn("torch.linalg", _pick(torch.linalg, TORCH_LINALG))
    functional = StandIn("torch.nn.functional", _pick(torch.nn.functional, TORCH_FUNCTIONAL))
    members["nn"] = StandIn("torch.nn", {"functional": functional})
    members["jit"] = StandIn(
        "torch.jit",
        {"script": _identity_decorator, "ignore": _identity_decorator, "unused": _identity_decorator},
    )
    return StandIn("torch", members)


def _device(spec: object = "cpu", index: object = None) -> torch.device:
    """Only the CPU exists in the sandbox; `torch.device("cuda:0")` in reward code maps to it."""
    return torch.device("cpu")


def build_modules() -> dict[str, StandIn]:
    """Stand-ins by the dotted name an import statement may use."""
    np_s = _numpy_standin()
    torch_s = _torch_standin()
    typing_s = StandIn("typing", {n: _Annotation(n) for n in TYPING_NAMES} | {"TYPE_CHECKING": False})
    math_s = StandIn("math", _pick(math, MATH_NAMES))
    return {
        "numpy": np_s,
        "numpy.linalg": np_s.linalg,
        "torch": torch_s,
        "torch.linalg": torch_s.linalg,
        "torch.nn": torch_s.nn,
        "torch.nn.functional": torch_s.nn.functional,
        "torch.jit": torch_s.jit,
        "math": math_s,
        "typing": typing_s,
        "__future__": StandIn("__future__", {"annotations": None}),
    }


ARRAY_ATTRS = frozenset(
    """
T all any argmax argmin argsort astype clip copy cumprod cumsum diagonal dot dtype flatten imag item
max mean min ndim nonzero prod ptp ravel real repeat reshape round shape size sort squeeze std sum
swapaxes take tolist trace transpose var conj conjugate fill
""".split()
)
TENSOR_ATTRS = frozenset(
    """
T abs abs_ absolute acos add add_ addcmul all amax amin any arccos argmax argmin argsort asin atan
atan2 bool ceil chunk clamp clamp_ clamp_max clamp_min clip clip_ clone contiguous cos cosh cpu
cross cumprod cumsum detach device diag diff dim div div_ dot double dtype eq exp expand expand_as
expm1 fill_ flatten flip float floor fmod gather ge gt half index_select int is_floating_point
isfinite isinf isnan item le lerp log log10 log1p log2 logical_and logical_not logical_or long lt
masked_fill masked_fill_ matmul max maximum mean median min minimum mm mul mul_ ndim ne neg negative
nonzero norm numel numpy permute pow prod reciprocal relu remainder repeat reshape reshape_as round
rsqrt shape sigmoid sign sin sinh size softmax sort split sqrt square squeeze std sub sub_ sum t tan
tanh to tolist topk transpose type type_as unbind unsqueeze var view view_as where zero_
requires_grad
""".split()
)
_BUILTIN_ATTRS: dict[type, frozenset[str]] = {
    dict: frozenset("get items keys values copy update setdefault pop".split()),
    list: frozenset("append extend index count copy pop insert sort reverse".split()),
    tuple: frozenset(["index", "count"]),
    set: frozenset("add update union intersection difference issubset issuperset copy".split()),
    str: frozenset("lower upper startswith endswith replace split strip join isdigit".split()),
    int: frozenset(["real", "imag", "bit_length"]),
    float: frozenset(["real", "imag", "is_integer"]),
    bool: frozenset(),
    complex: frozenset(["real", "imag", "conjugate"]),
    torch.Size: frozenset(["numel", "index", "count"]),
    torch.device: frozenset(["type", "index"]),
    torch.dtype: frozenset(["is_floating_point", "itemsize"]),
    np.dtype: frozenset(["name", "kind", "itemsize"]),
}


def guarded_getattr(obj: Any, name: str, *default: Any) -> Any:
    """`_getattr_` for restricted code: stand-ins by membership, everything else by a per-type allow-list."""
    if not isinstance(name, str) or name.startswith("_"):
        raise SandboxViolation(f"attribute {name!r} is not allowed in reward code.")
    if isinstance(obj, StandIn):
        if name in obj.__dict__:
            return obj.__dict__[name]
        if default:
            return default[0]
        return getattr(obj, name)  # raises the stand-in's explanatory error
    allowed = _allowed_attrs(obj)
    if name not in allowed:
        if default:
            return default[0]
        raise SandboxViolation(
            f"attribute {name!r} of {type(obj).__name__} is not allowed in reward code; "
            "use pure array functions and arithmetic."
        )
    if isinstance(obj, torch.Tensor) and name == "to":
        return _tensor_to(obj)
    return getattr(obj, name, *default)


def _allowed_attrs(obj: Any) -> frozenset[str]:
    if isinstance(obj, (np.ndarray, np.generic)):
        return ARRAY_ATTRS
    if isinstance(obj, torch.Tensor):
        return TENSOR_ATTRS
    for t, names in _BUILTIN_ATTRS.items():
        if type(obj) is t:
            return names
    return frozenset()


def _tensor_to(t: torch.Tensor) -> Callable[..., torch.Tensor]:
    """`tensor.to(...)` limited to dtype changes: devices other than the CPU do not exist here."""

    def to(*args: Any, **kwargs: Any) -> torch.Tensor:
        dtypes = [a for a in (*args, kwargs.get("dtype")) if isinstance(a, torch.dtype)]
        return t.to(dtypes[0]) if dtypes else t

    return to


class _ItemWriter:
    """What `_write_` hands back for arrays: item assignment passes through, attribute assignment does not."""

    __slots__ = ("_target",)
    _target: Any

    def __init__(self, target: Any) -> None:
        object.__setattr__(self, "_target", target)

    def __setitem__(self, key: Any, value: Any) -> None:
        self._target[key] = value

    def __delitem__(self, key: Any) -> None:
        del self._target[key]

    def __setattr__(self, key: str, value: Any) -> None:
        raise SandboxViolation(
            f"setting attribute {key!r} on {type(self._target).__name__} is not allowed in reward code."
        )


def guarded_write(obj: Any) -> Any:
    """`_write_` for restricted code: local containers are writable, arrays only by item."""
    if type(obj) in (dict, list, set):
        return obj
    if isinstance(obj, (np.ndarray, torch.Tensor)):
        return _ItemWriter(obj)
    raise SandboxViolation(f"{type(obj).__name__} objects cannot be modified in reward code.")


INPLACE_OPS: dict[str, Callable[[Any, Any], Any]] = {
    "+=": operator.iadd,
    "-=": operator.isub,
    "*=": operator.imul,
    "/=": operator.itruediv,
    "//=": operator.ifloordiv,
    "%=": operator.imod,
    "**=": operator.ipow,
    "@=": operator.imatmul,
    "&=": operator.iand,
    "|=": operator.ior,
    "^=": operator.ixor,
    "<<=": operator.ilshift,
    ">>=": operator.irshift,
}


def inplace_var(op: str, x: Any, y: Any) -> Any:
    """`_inplacevar_` for restricted code (`x += y` on a name)."""
    return INPLACE_OPS[op](x, y)
