"""Coarse structural priors from the macro table, behind one provider interface (`get_provider`)."""

from __future__ import annotations

from crwm.prior.base import (
    PriorContext,
    PriorProvider,
    RawPrior,
    candidate_mask,
    get_provider,
    no_prior,
    provider_names,
    register_provider,
    to_prior,
)
from crwm.prior.plugins import CheckpointPrior
from crwm.prior.regression import FitnessRegression, InterventionRegression

# Chosen by bench/distill.py: it recovers edges among variables as well as into score.
DEFAULT_PROVIDER = "intervention"


class _NoPrior:
    name = "none"

    def estimate(self, macro, variables, context):  # type: ignore[no-untyped-def]
        return no_prior(variables)


register_provider("intervention", lambda arg: InterventionRegression())
register_provider("fitness", lambda arg: FitnessRegression())
register_provider("none", lambda arg: _NoPrior())


def _checkpoint_factory(kind: str):  # type: ignore[no-untyped-def]
    return lambda arg: CheckpointPrior(kind, arg)


for _kind in ("avici", "limix", "cdfm"):
    register_provider(_kind, _checkpoint_factory(_kind))

__all__ = [
    "DEFAULT_PROVIDER",
    "CheckpointPrior",
    "FitnessRegression",
    "InterventionRegression",
    "PriorContext",
    "PriorProvider",
    "RawPrior",
    "candidate_mask",
    "get_provider",
    "no_prior",
    "provider_names",
    "register_provider",
    "to_prior",
]
