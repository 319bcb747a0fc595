"""Optional priors from pretrained causal foundation models (AVICI, LimiX, CDFM) in a local checkpoint folder.

None of these models can be downloaded by crwm: their packages fetch weights from a hub at run time,
and nothing is fetched here. A user who already has a checkpoint passes its folder, e.g.
`--prior avici:/models/avici-scm-v0`. The model reads the macro table as a sample of
[summaries..., fitness] rows and returns edge probabilities in the peers' convention (i -> j), which
are transposed to ours.

AVICI is loaded with the `avici` package (`avici.load_pretrained(checkpoint_dir=...)`). LimiX and CDFM
have no stable Python API to target, so their folder must hold an adapter file `crwm_adapter.py` that
defines `estimate(x: numpy.ndarray, names: list[str]) -> numpy.ndarray` (an (n, n) matrix, i -> j);
the adapter is where the user's own loading code lives.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pyarrow as pa

from crwm.artifact import from_peer
from crwm.errors import InputError
from crwm.prior.base import PriorContext, RawPrior
from crwm.prior.regression import macro_arrays

NO_DOWNLOAD = "no pretrained causal model can be downloaded here; pass a checkpoint folder you already have"
ADAPTER = "crwm_adapter.py"


def _sample(macro: pa.Table, names: list[str]) -> np.ndarray:
    a = macro_arrays(macro, names)
    if a.summaries is None:
        raise InputError(
            "a foundation-model prior needs run summaries (summary.<variable> columns) in the macro table; "
            "use --prior fitness for weight-only tables."
        )
    return np.column_stack([np.nan_to_num(a.summaries), a.fitness])


class CheckpointPrior:
    """A pretrained model behind the provider interface; `kind` is avici, limix or cdfm."""

    def __init__(self, kind: str, path: str | None) -> None:
        self.name = kind
        if not path:
            raise InputError(
                f"--prior {kind} needs a checkpoint folder, --prior {kind}:/path/to/checkpoint "
                f"({NO_DOWNLOAD})."
            )
        self.path = Path(path)
        if not self.path.is_dir():
            raise InputError(
                f"checkpoint folder {str(self.path)!r} for --prior {kind} does not exist ({NO_DOWNLOAD})."
            )

    def estimate(self, macro: pa.Table, variables: list[str], context: PriorContext) -> RawPrior:
        names = [v for v in variables if v != "score"]
        x = _sample(macro, names)
        probs = self._avici(x) if self.name == "avici" else self._adapter(x, names + ["score"])
        probs = np.asarray(probs, dtype=np.float64)
        n = len(names) + 1
        if probs.shape != (n, n):
            raise InputError(f"the {self.name} model returned shape {probs.shape}, expected ({n}, {n}).")
        M = from_peer(probs)
        np.fill_diagonal(M, 0.0)
        M[:, -1] = 0.0
        return RawPrior(M, names + ["score"], self.name, support=np.clip(M, 0, 1))

    def _avici(self, x: np.ndarray) -> np.ndarray:
        try:
            import avici  # type: ignore[import-not-found]
        except ImportError:
            raise InputError(
                "--prior avici needs the `avici` package (pip install avici) and a local checkpoint folder; "
                f"{NO_DOWNLOAD}."
            ) from None
        model = avici.load_pretrained(checkpoint_dir=str(self.path), expects_counts=False)
        return np.asarray(model(x=x))

    def _adapter(self, x: np.ndarray, names: list[str]) -> np.ndarray:
        file = self.path / ADAPTER
        if not file.is_file():
            raise InputError(
                f"--prior {self.name} expects {str(file)!r} defining estimate(x, names) -> (n, n) edge "
                f"probabilities (i -> j) that loads your checkpoint; {NO_DOWNLOAD}."
            )
        spec = importlib.util.spec_from_file_location(f"crwm_{self.name}_adapter", file)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        if not hasattr(module, "estimate"):
            raise InputError(f"{str(file)!r} has no function estimate(x, names); define it.")
        return module.estimate(x, names)
