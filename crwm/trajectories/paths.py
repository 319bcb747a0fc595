"""Resolve trajectory paths, refusing anything outside the allowed root directories."""

from __future__ import annotations

import os
from collections.abc import Sequence
from importlib import resources
from pathlib import Path

from crwm.errors import InputError

STEP_TABLE_SUFFIX = ".parquet"


def fixture_dir() -> Path:
    """The packaged directory of real recorded trajectories (one step-table Parquet file per task)."""
    return Path(str(resources.files("crwm").joinpath("data/trajectories")))


def default_roots() -> list[Path]:
    """The packaged fixtures, then the current working directory."""
    return [fixture_dir(), Path.cwd()]


def is_inside(path: Path, root: Path) -> bool:
    return path == root or root in path.parents


def resolve_path(path: str | os.PathLike[str], roots: Sequence[str | os.PathLike[str]] | None = None) -> Path:
    """The real path of `path` if it lies inside one of `roots` (default: `default_roots()`).

    A relative path is tried against each root in order. Symbolic links and `..` are resolved before
    the check, so neither can lead outside the roots.
    """
    allowed = [Path(r).resolve() for r in (default_roots() if roots is None else roots)]
    if not allowed:
        raise InputError("no allowed directories were given for trajectory paths; pass at least one root.")
    p = Path(path).expanduser()
    candidates = [p] if p.is_absolute() else [root / p for root in allowed]
    for c in candidates:
        real = c.resolve()
        if real.exists():
            if not any(is_inside(real, root) for root in allowed):
                raise InputError(
                    f"trajectory path {str(path)!r} resolves to {str(real)!r}, outside the allowed "
                    f"directories {[str(r) for r in allowed]}; move the file there or allow its directory."
                )
            return real
    raise InputError(
        f"trajectory path {str(path)!r} does not exist in any allowed directory "
        f"{[str(r) for r in allowed]}; check the name (packaged fixtures: "
        f"{', '.join(sorted(q.name for q in fixture_dir().glob('*' + STEP_TABLE_SUFFIX)))})."
    )


def output_path(path: str | os.PathLike[str], roots: Sequence[str | os.PathLike[str]] | None = None) -> Path:
    """Where to write an output file (a plot): inside an allowed root, never inside the packaged fixtures."""
    allowed = [Path(r).resolve() for r in (default_roots() if roots is None else roots)]
    writable = [r for r in allowed if r != fixture_dir().resolve()]
    p = Path(path).expanduser()
    p = p if p.is_absolute() else Path.cwd() / p
    parent = p.parent.resolve()
    if not any(is_inside(parent, root) for root in writable):
        raise InputError(
            f"output path {str(path)!r} is outside the writable allowed directories "
            f"{[str(r) for r in writable]}; write it inside one of them or allow its directory."
        )
    return parent / p.name


def step_table_files(path: str | os.PathLike[str], roots: Sequence[str | os.PathLike[str]] | None = None) -> list[Path]:
    """The step-table files that `path` names: the file itself, or every `*.parquet` file in a directory."""
    real = resolve_path(path, roots)
    if real.is_file():
        return [real]
    files = sorted(real.glob("*" + STEP_TABLE_SUFFIX))
    if not files:
        raise InputError(f"directory {str(real)!r} holds no step-table files (*.parquet); convert them first "
                         "with `crwm trajectories convert`.")
    allowed = [Path(r).resolve() for r in (default_roots() if roots is None else roots)]
    out = []
    for f in files:
        rf = f.resolve()
        if not any(is_inside(rf, root) for root in allowed):
            raise InputError(f"{str(f)!r} links to {str(rf)!r}, outside the allowed directories; remove the link.")
        out.append(rf)
    return out
