"""`list_components`: the pool, filtered by category, task or a free-text query."""

from __future__ import annotations

from pydantic import BaseModel, Field

from crwm.errors import InputError
from crwm.pool import CATEGORIES, Component, Pool, load_pool
from crwm.task import get_task


class ComponentList(BaseModel):
    """Pool components matching the filters, in pool order."""

    components: list[Component]
    categories: list[str] = Field(description="All categories of the pool.")
    total_in_pool: int


def list_components(
    category: str | None = None,
    task: str | None = None,
    query: str | None = None,
    pool: Pool | None = None,
) -> ComponentList:
    """Components of the pool, optionally only one `category`, only those a `task` computes, or matching `query`.

    `query` matches case-insensitively against name, aliases and description (all words must match).
    """
    pool = pool or load_pool()
    comps = list(pool.components)
    if category is not None:
        if category not in CATEGORIES:
            raise InputError(f"unknown category {category!r}; choose one of: {', '.join(CATEGORIES)}.")
        comps = [c for c in comps if c.category == category]
    if task is not None:
        wanted = set(get_task(task).components)
        comps = [c for c in comps if c.name in wanted]
    if query:
        words = query.lower().split()
        comps = [
            c
            for c in comps
            if all(
                w in " ".join([c.name, *c.aliases, c.description]).lower().replace("_", " ") or w in c.name
                for w in words
            )
        ]
    return ComponentList(components=comps, categories=list(CATEGORIES), total_in_pool=len(pool.components))
