"""What a job is: the hash of what determines its result, the group it can train in, and new run ids.

``run_config_hash`` names a result (a finished run is recognised by it), ``member_group_key``
names the runs that can train together as members of one stacked group, and ``run_id`` names a
new run or sweep directory (the OmegaConf resolver ``pgnn_run_id`` of ``conf/hydra``).
"""

from __future__ import annotations

import datetime
import hashlib
import json
import os
import secrets

from omegaconf import DictConfig, OmegaConf

_NOT_RESULT_SETTINGS = ("hydra", "output_dir", "resume", "workers", "paths")  # where/how, not what

# What members of one group may differ in: they share everything else (training data, split,
# network, optimiser, batch size, epoch cap, early stopping) and train as one stacked model.
MEMBER_SETTINGS = (
    "seed",
    "model.name",
    "model.use_penalty",
    "model.loss",
    "model.projection",
    "model.prior.wall_hz",
    "lambda_schedule",
    "lambda_imp",
)

# The λ schedules moved from pgnn.callbacks.lambda_schedule to pgnn.modules.lambda_rules (issue 22). A class's
# import path does not change a result, so the hash still sees the path the schedules had when the committed
# study was trained: its sweep directories stay finished (and resumable) instead of all training again.
_HASHED_TARGETS = {
    f"pgnn.modules.lambda_rules.{name}": f"pgnn.callbacks.lambda_schedule.{name}"
    for name in ("Constant", "Warm", "Cold", "Annealing", "ReLoBRaLo")
}


# Settings added after the first edition's study, at the value that reproduces it exactly: left out of the
# hash there (as config_hash leaves excitation none out of a dataset's), so the first edition's runs keep
# their hashes and its sweeps stay finished instead of all training again.
_NO_EXCITATION = {"name": "none"}
_EXACT_PRIOR = {"error": 0.0, "seed": 0}


def _without_neutral_settings(resolved: dict) -> None:
    """Drop ``excitation: none`` (top level and every env) and rigid_body's exact ``model.prior``, in place."""
    if resolved.get("excitation") == _NO_EXCITATION:
        del resolved["excitation"]
    for env in (resolved.get("scenario", {}).get("envs") or {}).values():
        if isinstance(env, dict) and env.get("excitation") == _NO_EXCITATION:
            del env["excitation"]
    model = resolved.get("model", {})
    if model.get("baseline") == "rigid_body" and model.get("prior") == _EXACT_PRIOR:
        del model["prior"]


def run_config_hash(cfg: DictConfig) -> str:
    """Hash of everything that determines a run's result (not where it writes, nor how data is generated)."""
    resolved = {
        key: OmegaConf.to_container(cfg[key], resolve=True) if OmegaConf.is_config(cfg[key]) else cfg[key]
        for key in cfg
        if key not in _NOT_RESULT_SETTINGS
    }
    _without_neutral_settings(resolved)
    schedule = resolved.get("lambda_schedule")
    if isinstance(schedule, dict) and schedule.get("_target_") in _HASHED_TARGETS:
        resolved["lambda_schedule"] = {**schedule, "_target_": _HASHED_TARGETS[schedule["_target_"]]}
    return hashlib.sha256(json.dumps(resolved, sort_keys=True, default=str).encode()).hexdigest()[:16]


def member_group_key(cfg: DictConfig) -> str:
    """Runs with equal keys can be trained together as members of one group (``train_group``)."""
    plain = OmegaConf.to_container(cfg, resolve=False)
    for key in (*_NOT_RESULT_SETTINGS, "experiment_name"):
        plain.pop(key, None)
    plain["output_dir"] = "<the job's directory>"  # paths below it (checkpoints, logs) are per job
    shared = OmegaConf.to_container(OmegaConf.create(plain), resolve=True)
    for dotted in MEMBER_SETTINGS:
        *parents, leaf = dotted.split(".")
        node = shared
        for part in parents:
            node = node.get(part, {})
        node.pop(leaf, None)
    return hashlib.sha256(json.dumps(shared, sort_keys=True, default=str).encode()).hexdigest()[:16]


def run_id() -> str:
    """A new id for a run or sweep directory: time, pid and a random suffix."""
    return f"{datetime.datetime.now():%Y-%m-%d_%H-%M-%S}_{os.getpid()}{secrets.token_hex(2)}"


# use_cache: the value is stored in the config the first time it is resolved, and Hydra's
# launchers copy that cache into every job's config (also into joblib and submitit worker
# processes), so every resolution of hydra.run.dir / hydra.sweep.dir of one launch agrees.
if not OmegaConf.has_resolver("pgnn_run_id"):
    OmegaConf.register_new_resolver("pgnn_run_id", run_id, use_cache=True)
