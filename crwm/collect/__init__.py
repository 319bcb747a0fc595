"""Collection of the macro and micro data: do-interventions on reward weights, each one PPO run."""

from __future__ import annotations

from crwm.collect.assemble import Assembled, assemble
from crwm.collect.interventions import Intervention, sample_interventions, spec_id_of
from crwm.collect.job import collect, make_job
from crwm.collect.manifest import Job, RunRecord, read_manifest, read_records
from crwm.collect.runners import JobReport

__all__ = [
    "Assembled",
    "Intervention",
    "Job",
    "JobReport",
    "RunRecord",
    "assemble",
    "collect",
    "make_job",
    "read_manifest",
    "read_records",
    "sample_interventions",
    "spec_id_of",
]
