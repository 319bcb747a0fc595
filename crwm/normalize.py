"""Task-specific component names mapped onto the pool: rules first, explicit aliases where rules fail."""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Iterable
from typing import Literal

from pydantic import BaseModel

from crwm.pool import Pool, load_pool

PREFIXES = ("r_", "w_", "active_", "rew_", "reward_", "penalty_")
# "bouns" is a misspelling of "bonus" that occurs in released reward code.
SUFFIXES = ("_reward", "_rewards", "_rew", "_penalty", "_bonus", "_bouns", "_cost", "_term")
COST_SUFFIXES = ("_penalty", "_cost")

# Object nouns: whatever is manipulated maps to `object` (the paper's pot/scissors/bottle example).
OBJECT_NOUNS = frozenset(
    "object obj objects another pot scissors bottle cap cube block box peg ball sphere puck pen egg cup mug "
    "kettle can plate bowl tool item hammer key bucket switch".split()
)
# Articulated parts: their opening and motion are one family of components.
ARTICULATION_NOUNS = frozenset("door drawer cabinet faucet hinge lid articulation valve".split())
HAND_NOUNS = frozenset("hand hands tcp gripper ee eef effector palm arm robot".split())
SYNONYMS = {
    "dist": "distance",
    "pos": "position",
    "loc": "position",
    "location": "position",
    "vel": "velocity",
    "speed": "velocity",
    "linvel": "velocity",
    "ang": "angular",
    "angvel": "angular_velocity",
    "rot": "orientation",
    "rotation": "orientation",
    "orient": "orientation",
    "quat": "orientation",
    "target": "goal",
    "tgt": "goal",
    "fingertips": "fingertip",
    "fingers": "finger",
    "tip": "fingertip",
    "up": "upright",
    "open": "openness",
    "opening": "openness",
    "grasped": "grasp",
    "grasping": "grasp",
    "lifted": "lift",
    "contacts": "contact",
    "actions": "action",
}
# Sides and counts qualify an entity without changing the quantity.
STOP_TOKENS = frozenset("to and of the from with is left right both".split())
# Tokens a name may leave implicit: `hand_to_object` means their distance, `vel` the object's velocity.
IMPLICIT_TOKENS = {"distance": 0.75, "object": 0.7, "task": 0.8, "articulation": 0.7}

Method = Literal["exact", "rule", "alias", "unmapped"]


class Mapping(BaseModel):
    """How one task-specific name maps onto the pool."""

    name: str
    component: str | None
    method: Method
    confidence: float
    stem: str
    sense_hint: Literal["reward", "cost"] | None = None
    note: str = ""


def _strip(name: str) -> tuple[str, Literal["reward", "cost"] | None]:
    s = re.sub(r"[^a-z0-9]+", "_", name.strip().lower()).strip("_")
    sense: Literal["reward", "cost"] | None = None
    changed = True
    while changed:
        changed = False
        for p in PREFIXES:
            if s.startswith(p) and len(s) > len(p):
                sense = "cost" if p == "penalty_" else sense
                s, changed = s[len(p) :], True
        for suf in SUFFIXES:
            if s.endswith(suf) and len(s) > len(suf):
                sense = "cost" if suf in COST_SUFFIXES else (sense or "reward")
                s, changed = s[: -len(suf)], True
    return s, sense


def canonical_tokens(stem: str) -> tuple[Counter[str], bool]:
    """Token multiset of a stripped name after noun substitution and synonyms; also whether anything changed.

    A multiset, so that `hand_hand_distance` differs from `hand_distance`; repeated object nouns
    (`distance_object_another`) collapse, since both name the manipulated object.
    """
    out: Counter[str] = Counter()
    substituted = False
    for tok in stem.split("_"):
        if not tok or tok in STOP_TOKENS:
            continue
        t = SYNONYMS.get(tok, tok)
        if t in OBJECT_NOUNS:
            t = "object"
        elif t in ARTICULATION_NOUNS:
            t = "articulation"
        elif t in HAND_NOUNS:
            t = "hand"
        substituted |= t != tok
        for part in t.split("_"):
            if part == "object" and out["object"]:
                continue
            out[part] += 1
    return out, substituted


def normalize_name(name: str, pool: Pool | None = None) -> Mapping:
    """Map one task-specific name (`pot_position`, `w_hand_dist_reward`) onto a pool component."""
    pool = pool or load_pool()
    raw = re.sub(r"[^a-z0-9]+", "_", name.strip().lower()).strip("_")
    stem, sense = _strip(name)
    if raw in pool:
        return Mapping(name=name, component=raw, method="exact", confidence=1.0, stem=raw, sense_hint=sense)
    if stem in pool:
        return Mapping(name=name, component=stem, method="exact", confidence=1.0, stem=stem, sense_hint=sense)
    tokens, substituted = canonical_tokens(stem)
    found = _match_rule(tokens, substituted, pool)
    if found is None and tokens["object"] and len(tokens) > 1:
        # `success_object`, `bottle_hold`: the object noun only qualifies the quantity.
        found = _match_rule(tokens - Counter(object=1), True, pool, scale=0.9)
    if found is not None:
        return Mapping(
            name=name, component=found[1], method="rule", confidence=round(found[0], 3), stem=stem, sense_hint=sense
        )
    stems = {stem, "_".join(sorted(tokens.elements())), "_".join(sorted((tokens - Counter(object=1)).elements()))}
    for comp in pool.components:
        for alias in comp.aliases:
            if alias in stems or "_".join(sorted(canonical_tokens(alias)[0].elements())) in stems:
                return Mapping(
                    name=name, component=comp.name, method="alias", confidence=0.8, stem=stem, sense_hint=sense
                )
    return Mapping(
        name=name,
        component=None,
        method="unmapped",
        confidence=0.0,
        stem=stem,
        sense_hint=sense,
        note=f"no pool component matches {stem!r}; propose a pool extension named {stem!r} or add an alias.",
    )


def _match_rule(tokens: Counter[str], substituted: bool, pool: Pool, scale: float = 1.0) -> tuple[float, str] | None:
    """Best pool component whose token multiset covers `tokens`, leaving only implicit tokens unsaid."""
    best: tuple[float, str] | None = None
    for comp in pool.components:
        ctoks, _ = canonical_tokens(comp.name)
        if not tokens or any(tokens[t] > ctoks[t] for t in tokens):
            continue
        missing = ctoks - tokens
        if any(m not in IMPLICIT_TOKENS for m in missing) or not set(tokens) - set(IMPLICIT_TOKENS):
            continue
        conf = scale * (0.95 if substituted else 1.0)
        for m, k in missing.items():
            conf *= IMPLICIT_TOKENS[m] ** k
        if best is None or conf > best[0]:
            best = (conf, comp.name)
    return best


class NormalizationReport(BaseModel):
    """Counts and per-name mappings for a set of names."""

    mappings: list[Mapping]
    counts: dict[str, int]
    proposed_extensions: list[str]

    @property
    def coverage(self) -> float:
        n = len(self.mappings)
        return 0.0 if n == 0 else sum(m.component is not None for m in self.mappings) / n


def normalize_names(names: Iterable[str], pool: Pool | None = None) -> NormalizationReport:
    """Normalize many names; nothing is dropped: unmapped names are returned as proposed pool extensions."""
    pool = pool or load_pool()
    mappings = [normalize_name(n, pool) for n in names]
    counts = {m: sum(x.method == m for x in mappings) for m in ("exact", "rule", "alias", "unmapped")}
    proposed = sorted({x.stem for x in mappings if x.component is None})
    return NormalizationReport(mappings=mappings, counts=counts, proposed_extensions=proposed)
