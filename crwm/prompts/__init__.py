"""Jinja2 prompt templates and their rendering; a user template directory overrides the packaged ones."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import jinja2

from crwm.errors import InputError

TEMPLATES = {
    "causal_system": "causal_system.j2",
    "task": "task.j2",
    "zero_shot_system": "zero_shot_system.j2",
    "llm_prior": "llm_prior.j2",
}


def _environment(template_dir: str | Path | None) -> jinja2.Environment:
    if template_dir is not None and not Path(template_dir).is_dir():
        raise InputError(f"template directory {str(template_dir)!r} does not exist; pass a folder of .j2 files.")
    return _cached_environment(None if template_dir is None else str(Path(template_dir).resolve()))


@lru_cache(maxsize=16)
def _cached_environment(template_dir: str | None) -> jinja2.Environment:
    # One environment per folder: Jinja then compiles each template once, and its loader still
    # re-reads a template whose file changed (auto_reload), so user edits take effect.
    loaders: list[jinja2.BaseLoader] = []
    if template_dir is not None:
        loaders.append(jinja2.FileSystemLoader(template_dir))
    loaders.append(jinja2.FileSystemLoader(str(resources.files("crwm") / "prompts")))
    return jinja2.Environment(
        loader=jinja2.ChoiceLoader(loaders),
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
        autoescape=False,
    )


def render(name: str, template_dir: str | Path | None = None, **context: Any) -> str:
    """Render one template by name (a key of TEMPLATES); deterministic for the same context."""
    if name not in TEMPLATES:
        raise InputError(f"unknown prompt template {name!r}; choose one of {sorted(TEMPLATES)}.")
    try:
        return _environment(template_dir).get_template(TEMPLATES[name]).render(**context)
    except jinja2.UndefinedError as e:
        raise InputError(f"template {name!r} needs a value it was not given: {e.message}.") from None
    except jinja2.TemplateError as e:
        raise InputError(f"template {name!r} could not be rendered: {e}.") from None


def template_source(name: str, template_dir: str | Path | None = None) -> str:
    """The raw text of a template (after user overrides)."""
    if name not in TEMPLATES:
        raise InputError(f"unknown prompt template {name!r}; choose one of {sorted(TEMPLATES)}.")
    env = _environment(template_dir)
    assert env.loader is not None
    return env.loader.get_source(env, TEMPLATES[name])[0]


def render_causal_prompt(
    triplets: Sequence[Sequence[Any]],
    valid: Sequence[str],
    spurious: Sequence[str],
    score: str = "score",
    template_dir: str | Path | None = None,
) -> str:
    """The causal-guided system prompt (causal pruning + task-specific selection) for a set of triplets."""
    return render(
        "causal_system", template_dir, triplets=list(triplets), valid=list(valid), spurious=list(spurious), score=score
    )


def render_task_prompt(
    task_id: str,
    description: str,
    observation_space: Mapping[str, Sequence[int]],
    template_dir: str | Path | None = None,
) -> str:
    """The task prompt: description, observation names and shapes, the reward contract, output rules."""
    return render(
        "task", template_dir, task_id=task_id, description=description, observation_space=dict(observation_space)
    )
