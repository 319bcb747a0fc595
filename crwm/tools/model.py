"""Loading the CRWM a tool works on, cached by path and modification time, with its provenance warning."""

from __future__ import annotations

from pathlib import Path

from crwm.artifact import CRWMArtifact, load_artifact
from crwm.graph import CausalGraph

SYNTHETIC_WARNING = (
    "This CRWM is synthetic: it was distilled from generated data, not from RL runs on real tasks. "
    "Treat its valid/spurious split as an illustration until a CRWM distilled from collected data is loaded."
)

_cache: dict[tuple[str, float], CausalGraph] = {}


def load_graph(model: str | Path | None = None) -> CausalGraph:
    """The thresholded graph of the artifact at `model` (None: the packaged default)."""
    key = (
        ("<default>", 0.0)
        if model is None
        else (str(Path(model).resolve()), Path(model).stat().st_mtime if Path(model).exists() else -1.0)
    )
    graph = _cache.get(key)
    if graph is None:
        # Built before it is published, and returned from the local name: a server calls this from
        # many threads at once, and another thread may clear the cache between two lines here.
        graph = CausalGraph(load_artifact(model))
        _cache.clear()
        _cache[key] = graph
    return graph


def provenance_warnings(artifact: CRWMArtifact) -> list[str]:
    return [SYNTHETIC_WARNING] if artifact.is_synthetic else []
