"""`synthesize_reward`: reward code written directly from the CRWM graph, without an LLM.

The reward keeps only the components the graph calls valid (a directed path to `score`). Each term's
coefficient has the sign of the component's pool sense (rewards +, costs -) and the size of its total
causal effect on score (`CausalGraph.effect_on_score`) relative to the largest among the chosen terms;
spurious components are absent from the code. It is a starting point for an agent and an honest
reference for what the CRWM alone gives.

Each term is computed from the task's observations by a recipe over observation *roles*. A role is
found by the first observation name in its list below that the observation space has (then by mapping
the names onto the pool, e.g. `ee_pos` -> `hand_position`):

    hand position      grip_pos, fingertip_pos, tips_arm, tcp_pos, ee_pos, eef_pos, hand_pos
    object position    object_pos, obj_pos, cube_pos, block_pos, puck_pos
    goal position      goal_pos, target_pos, goal
    hand velocity      grip_velp, tcp_vel, ee_vel, hand_vel, hand_velocity
    object velocity    object_velp, object_vel, obj_vel, object_velocity
    object ang. vel.   object_velr, object_angvel, object_angular_velocity
    joint velocity     qvel, joint_vel, joint_velocity
    action             action, actions
    previous action    prev_action, last_action, previous_action
    gripper state      gripper_state, gripper_width, gripper_opening

Distances are Euclidean norms of position differences, velocities norms of velocity vectors, heights
the z coordinate (last axis index 2). An observation named like the component itself is used directly,
reduced by the component's `node_value` rule; so is the observation the task's `component_sources`
names for a component no recipe computes.
Components no recipe can compute from the observations (a grasp or success indicator, a height
threshold relative to an unobserved resting height) are listed in `not_computable`, never guessed.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, Field

from crwm.errors import InputError
from crwm.normalize import normalize_name
from crwm.pool import Component, Pool, load_pool
from crwm.task import REWARD_FUNCTION, get_task, parse_observation_space
from crwm.tools.graph import query_causal_graph
from crwm.tools.model import load_graph

# Within this distance (in the observations' length unit, metres for the registered tasks) a position
# counts as reached; named in the generated code so an agent can tune it.
GOAL_TOLERANCE = 0.05

ROLES: dict[str, tuple[tuple[str, ...], str | None]] = {
    # role: (observation names tried in order, pool component whose normalized names also qualify)
    "hand_pos": (
        ("grip_pos", "fingertip_pos", "tips_arm", "tcp_pos", "ee_pos", "eef_pos", "hand_pos"),
        "hand_position",
    ),
    "object_pos": (("object_pos", "obj_pos", "cube_pos", "block_pos", "puck_pos"), "object_position"),
    "goal_pos": (("goal_pos", "target_pos", "goal"), "goal_position"),
    "hand_vel": (("grip_velp", "tcp_vel", "ee_vel", "hand_vel", "hand_velocity"), None),
    "object_vel": (("object_velp", "object_vel", "obj_vel", "object_velocity"), None),
    "object_angvel": (("object_velr", "object_angvel", "object_angular_velocity"), None),
    "joint_vel": (("qvel", "joint_vel", "joint_velocity"), None),
    "action": (("action", "actions"), None),
    "prev_action": (("prev_action", "last_action", "previous_action"), None),
    "gripper": (("gripper_state", "gripper_width", "gripper_opening"), None),
}


def _norm(expr: str) -> str:
    inner = f"({expr})" if " " in expr else expr
    return f"np.sqrt(np.sum({inner} ** 2, axis=-1))"


# component: (roles it needs, expression over the roles' observation names as {role})
RECIPES: dict[str, tuple[tuple[str, ...], str]] = {
    "hand_object_distance": (("hand_pos", "object_pos"), _norm("{object_pos} - {hand_pos}")),
    "object_goal_distance": (("object_pos", "goal_pos"), _norm("{goal_pos} - {object_pos}")),
    "hand_goal_distance": (("hand_pos", "goal_pos"), _norm("{goal_pos} - {hand_pos}")),
    "goal_reached": (
        ("hand_pos", "goal_pos"),
        f"np.where({_norm('{goal_pos} - {hand_pos}')} < GOAL_TOLERANCE, 1.0, 0.0)",
    ),
    "object_placed": (
        ("object_pos", "goal_pos"),
        f"np.where({_norm('{goal_pos} - {object_pos}')} < GOAL_TOLERANCE, 1.0, 0.0)",
    ),
    "object_height": (("object_pos",), "{object_pos}[..., 2]"),
    "object_velocity": (("object_vel",), _norm("{object_vel}")),
    "object_angular_velocity": (("object_angvel",), _norm("{object_angvel}")),
    "hand_velocity": (("hand_vel",), _norm("{hand_vel}")),
    "joint_velocity": (("joint_vel",), _norm("{joint_vel}")),
    "object_velocity_to_goal": (
        ("object_vel", "object_pos", "goal_pos"),
        "np.sum({object_vel} * ({goal_pos} - {object_pos}), axis=-1) / "
        f"({_norm('{goal_pos} - {object_pos}')} + 1e-6)",
    ),
    "action_magnitude": (("action",), _norm("{action}")),
    "action_rate": (("action", "prev_action"), _norm("{action} - {prev_action}")),
    "gripper_opening": (("gripper",), "np.sum({gripper}, axis=-1)"),
}

NOT_COMPUTABLE_WHY = {
    "is_grasped": "a grasp indicator needs contact information, which no observation carries",
    "object_lifted": "lifting is relative to the object's resting height, which is not an observation",
    "object_displacement": "displacement is relative to the object's initial position, which is not an observation",
    "success": "the task's success condition is not an observation; it is what the reward should lead to",
}


class RewardTerm(BaseModel):
    component: str
    coefficient: float = Field(description="Signed weight of the term in total.")
    sense: str = Field(description="The component's pool sense: reward (maximize) or cost (minimize).")
    effect_on_score: float = Field(description="The CRWM's signed total causal effect of the component on score.")
    expression: str = Field(description="How the term is computed from the observations.")
    observations: list[str]


class NotComputable(BaseModel):
    component: str
    reason: str


class SynthesizedReward(BaseModel):
    """Reward code written from the graph alone, with how each term was chosen and what was left out."""

    code: str = Field(description="Python source defining compute_reward(<observation names>) -> (total, components).")
    function: str = REWARD_FUNCTION
    parameters: list[str] = Field(description="The observation names compute_reward takes, in order.")
    observations_used: list[str] = Field(description="The observation names the terms actually read.")
    terms: list[RewardTerm]
    not_computable: list[NotComputable] = Field(
        description="Valid components no recipe can compute from the observations; add them by hand if you can."
    )
    not_covered: list[str] = Field(description="Names the CRWM does not know: neither used nor pruned.")
    spurious: list[str] = Field(
        description="Components the CRWM calls spurious: absent from the code; pass them to validate_reward_code."
    )
    provenance: str
    warnings: list[str] = Field(default_factory=list)


@dataclass(frozen=True)
class _Term:
    component: Component
    expression: str
    observations: list[str]


def find_roles(space: Mapping[str, list[int]], pool: Pool) -> dict[str, str]:
    """role -> the observation name that plays it (see ROLES), for the roles the space has."""
    roles: dict[str, str] = {}
    for role, (names, pool_name) in ROLES.items():
        found = next((n for n in names if n in space), None)
        if found is None and pool_name is not None:
            found = next((n for n in space if normalize_name(n, pool).component == pool_name), None)
        if found is not None:
            roles[role] = found
    return roles


def _direct_expression(component: Component, obs: str) -> str:
    """An observation that carries the component itself, reduced by the component's node_value rule."""
    if component.node_value == "norm":
        return _norm(obs)
    scalar = f"{obs}[..., 0]"
    return f"np.where({scalar} > 0.5, 1.0, 0.0)" if component.node_value == "indicator" else scalar


def _term_for(
    component: Component, space: Mapping[str, list[int]], roles: Mapping[str, str], sources: Mapping[str, str]
) -> _Term | str:
    """The term computing `component` from the observations, or why it cannot be computed.

    In order: an observation named like the component; a recipe over roles; the observation the
    task's `component_sources` names (reduced by the component's node_value rule).
    """
    if component.name in space:
        return _Term(component, _direct_expression(component, component.name), [component.name])
    if component.name == "time_penalty" and space:
        first = next(iter(space))
        return _Term(component, f"np.ones_like({first}[..., 0])", [first])
    missing: list[str] = []
    if component.name in RECIPES:
        needed, template = RECIPES[component.name]
        missing = [r for r in needed if r not in roles]
        if not missing:
            obs = [roles[r] for r in needed]
            return _Term(component, template.format(**{r: roles[r] for r in needed}), list(dict.fromkeys(obs)))
    source = sources.get(component.name)
    if source is not None and source in space:
        return _Term(component, _direct_expression(component, source), [source])
    if missing:
        wanted = "; ".join(f"{r.replace('_', ' ')}: one of {', '.join(ROLES[r][0])}" for r in missing)
        return f"needs observations the space lacks ({wanted})"
    return NOT_COMPUTABLE_WHY.get(component.name, "no recipe computes it from observations")


def _coefficients(terms: Sequence[_Term], effects: Mapping[str, float]) -> list[float]:
    """sign from the pool sense, size |effect| / max |effect| over the chosen terms (equal if all are 0)."""
    mags = [abs(effects.get(t.component.name, 0.0)) for t in terms]
    top = max(mags, default=0.0)
    sizes = [m / top for m in mags] if top > 0 else [1.0] * len(terms)
    return [
        (-1.0 if t.component.sense == "cost" else 1.0) * float(f"{s:.4g}") for t, s in zip(terms, sizes, strict=True)
    ]


def _render(
    parameters: Sequence[str],
    terms: Sequence[_Term],
    coefficients: Sequence[float],
    header: str,
) -> str:
    # A term named like an observation would shadow the argument it may be computed from.
    local = {t.component.name: t.component.name + ("_value" if t.component.name in parameters else "") for t in terms}
    lines = [f'"""{header}"""', "", "import numpy as np", ""]
    if any("GOAL_TOLERANCE" in t.expression for t in terms):
        lines += [f"GOAL_TOLERANCE = {GOAL_TOLERANCE}", ""]
    signature = f"def {REWARD_FUNCTION}({', '.join(parameters)}):"
    if len(signature) > 100:
        signature = f"def {REWARD_FUNCTION}(\n" + "".join(f"    {p},\n" for p in parameters) + "):"
    lines += ["", signature]
    for t in terms:
        lines.append(f"    {local[t.component.name]} = {t.expression}")
    total = ""
    for i, (t, c) in enumerate(zip(terms, coefficients, strict=True)):
        term = f"{abs(c):.4g} * {local[t.component.name]}"
        total += ("-" if c < 0 else "") + term if i == 0 else f" {'-' if c < 0 else '+'} {term}"
    lines.append(f"    total = {total}")
    lines.append("    components = {")
    lines += [f'        "{t.component.name}": {local[t.component.name]},' for t in terms]
    lines.append("    }")
    lines.append("    return total, components")
    return "\n".join(lines) + "\n"


def synthesize_reward(
    task: str | None = None,
    components: Sequence[str] | None = None,
    observation_space: Mapping[str, Any] | None = None,
    model: str | Path | None = None,
    pool: Pool | None = None,
) -> SynthesizedReward:
    """Write `compute_reward` for a registered `task` (or for `components` over `observation_space`) from the graph.

    `components` may be task-specific names (they are normalized onto the pool); they default to the
    task's components. `observation_space` defaults to the task's and is required without a task.
    """
    if task is None and components is None:
        raise InputError(
            "synthesize_reward needs a task or a list of components; pass task (e.g. 'FetchPush-v4') "
            "or components with an observation_space."
        )
    spec = get_task(task) if task is not None else None
    if observation_space is None:
        if spec is None:
            raise InputError(
                "synthesize_reward needs an observation_space when no task is given, e.g. "
                '{"grip_pos": [3], "object_pos": [3], "goal_pos": [3]}, so that it knows what the reward can read.'
            )
        observation_space = spec.observation_space
    space = parse_observation_space(observation_space)
    if not space:
        raise InputError("observation_space is empty; give at least one observation name with its shape.")
    pool = pool or load_pool()
    query = query_causal_graph(components=components, task=task, observation_space=space, model=model)
    graph = load_graph(model)
    effects = graph.effect_on_score()
    roles = find_roles(space, pool)
    sources = spec.component_sources if spec is not None else {}

    terms: list[_Term] = []
    not_computable: list[NotComputable] = []
    for name in query.valid:
        if name not in pool:
            not_computable.append(
                NotComputable(component=name, reason="it is a CRWM variable but not a pool component")
            )
            continue
        found = _term_for(pool.get(name), space, roles, sources)
        if isinstance(found, str):
            not_computable.append(NotComputable(component=name, reason=found))
        else:
            terms.append(found)
    if not terms:
        raise InputError(
            f"none of the valid components ({', '.join(query.valid) or 'none'}) can be computed from the "
            f"observations {sorted(space)}; add observations the recipes need (see not_computable in "
            "synthesize_reward's documentation) or write the reward by hand from query_causal_graph."
        )
    coefficients = _coefficients(terms, effects)
    warnings = list(query.warnings)
    for t in terms:
        effect = effects.get(t.component.name, 0.0)
        if effect != 0.0 and (effect > 0) != (t.component.sense == "reward"):
            warnings.append(
                f"the CRWM's effect of {t.component.name} on {graph.score} is {effect:+.3g}, against its pool sense "
                f"({t.component.sense}); the coefficient follows the sense. Check the term before training."
            )
    parameters = list(space)
    summary = ", ".join(f"{c:+.4g} * {t.component.name}" for t, c in zip(terms, coefficients, strict=True))
    header = (
        f"Reward for {spec.id if spec else 'a custom task'} written from the CRWM graph by synthesize_reward "
        f"(no LLM).\n\nTerms: {summary}.\nLeft out as spurious: {', '.join(query.spurious) or 'none'}.\n"
    )
    code = _render(parameters, terms, coefficients, header)
    used = list(dict.fromkeys(o for t in terms for o in t.observations))
    return SynthesizedReward(
        code=code,
        parameters=parameters,
        observations_used=used,
        terms=[
            RewardTerm(
                component=t.component.name,
                coefficient=c,
                sense=t.component.sense,
                effect_on_score=effects.get(t.component.name, 0.0),
                expression=t.expression,
                observations=t.observations,
            )
            for t, c in zip(terms, coefficients, strict=True)
        ],
        not_computable=not_computable,
        not_covered=list(query.not_covered),
        spurious=list(query.spurious),
        provenance=query.provenance,
        warnings=warnings,
    )
