"""The library behind ``python -m pgnn.train``: config checks, job identity, building the Lightning objects, training.

Rooms: ``checks`` (every setting validated once, before any data or directory), ``identity`` (config
hash, group key, run id), ``job`` (planning a job, claiming its directory, cleaning up a failed start),
``build`` (``build(cfg)``: the module and data module for your own training script; a group's data
module, module, callbacks, trainer), ``group`` (training a group of members),
``record`` (results.json and the loggers' test scores), ``logs`` (what training says in the log),
``control`` (the control metrics of a trained group), ``rollouts`` (trained runs rolled out in the
controller, one alone or a sweep's in lockstep: what ``python -m pgnn.rollouts`` runs).
"""

from pgnn.training.build import build, build_datamodule
from pgnn.training.checks import build_schedule, check_config, schedule_params
from pgnn.training.group import train, train_group
from pgnn.training.identity import MEMBER_SETTINGS, member_group_key, run_config_hash, run_id
from pgnn.training.job import JobPlan, on_job_failed, plan_job
from pgnn.training.logs import log_lightning_through_hydra
from pgnn.training.record import hyperparameters

__all__ = [
    "MEMBER_SETTINGS",
    "JobPlan",
    "build",
    "build_datamodule",
    "build_schedule",
    "check_config",
    "hyperparameters",
    "log_lightning_through_hydra",
    "member_group_key",
    "on_job_failed",
    "plan_job",
    "run_config_hash",
    "run_id",
    "schedule_params",
    "train",
    "train_group",
]
