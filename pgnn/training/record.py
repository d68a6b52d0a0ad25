"""What a run records: its ``results.json`` (what it is, its data, how it trained, its test scores), the
test scores in its own loggers, and the line that ends its log.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from pgnn.callbacks.members import MemberRecord
from pgnn.callbacks.progress import format_duration
from pgnn.callbacks.throughput import Throughput
from pgnn.data.datamodule import ContactDataModule
from pgnn.results import RESULTS_FORMAT_VERSION
from pgnn.training.checks import schedule_params
from pgnn.training.job import Member

log = logging.getLogger(__name__)

# the one-step and control metrics beside mse and nmse in TensorBoard's HPARAMS tab (docs/training.md "Control metrics")
CONTROL_HPARAM_METRICS = ("nmse_pooled", "tip_acc_rms", "tau_jacobian_error", "off_path_nmse")
NO_TRAINING_STEP = {"kind": "none", "fallback_reason": None, "compile_s": None}  # a baseline's


def with_env_names(test: dict, env_names: list[str]) -> dict:
    """``test`` with its ``per_env`` scores keyed by env name instead of the env's index in ``env_names``."""
    named = dict(test)
    named["per_env"] = {env_names[i]: metrics for i, metrics in test.get("per_env", {}).items()}
    return named


def trained_summary(
    *,
    record: MemberRecord | None,
    step: dict,
    throughput: Throughput | None,
    member_dirs: list[str],
    resumed_from: str | None,
) -> dict[str, Any]:
    """How a run trained, as results.json records it; ``record`` and ``throughput`` None: a baseline (not trained).

    Args:
        record: The member's stopping and checkpoint record.
        step: The training step's kind (compiled/eager), fallback_reason and compile_s.
        throughput: The group's training throughput (per member).
        member_dirs: The directories of the group it trained in (its own among them).
        resumed_from: The checkpoint it resumed from.
    """
    tested_best = record is not None and bool(record.best_path)
    return {
        "epochs_run": record.epochs_run if record is not None else 0,
        "best_epoch": record.checkpoint_epoch if tested_best else None,  # 0-based epoch tested
        "best_val_mse": record.checkpoint_score if tested_best else None,
        "stopped_early": record is not None and record.stopped_epoch is not None,
        "resumed_from": resumed_from,
        "training_step": step,
        "group": {
            "members": len(member_dirs),
            "member_dirs": member_dirs,
            "member_samples_per_s": throughput.samples_per_second * len(member_dirs) if throughput else None,
        },
        "train_time_s": throughput.seconds if throughput else 0.0,
        "throughput_samples_per_s": throughput.samples_per_second if throughput else None,
        "throughput_per_epoch": throughput.epoch_rates if throughput else [],
        "checkpoint": (record.best_path or "") if record is not None else "",
    }


def hyperparameters(cfg: DictConfig) -> dict[str, Any]:
    """What distinguishes a run in a sweep, flat (TensorBoard's HPARAMS tab): scenario, regime, model, λ, seed, ..."""
    return {
        "scenario": cfg.scenario.name,
        "regime": cfg.regime.regime,
        "model": cfg.model.name,
        "lambda_schedule": cfg.lambda_schedule.name if cfg.model.use_penalty else "none",
        "lambda_imp": float(cfg.lambda_imp) if cfg.model.use_penalty else 0.0,
        "penalty": cfg.model.loss.penalty if cfg.model.use_penalty else "none",
        "second_order": bool(cfg.model.loss.second_order) if cfg.model.use_penalty else False,
        "seed": -1 if cfg.seed is None else int(cfg.seed),
        "split_seed": int(cfg.data.split_seed),
    }


def log_test_scores(loggers: list[Any], cfg: DictConfig, test: dict, best_val_mse: float | None, step: int) -> None:
    """The test scores and the run's hyperparameters to each of the run's own loggers, which are then closed."""
    scalars = {f"test/{key}": v for key, v in test.items() if isinstance(v, float) and math.isfinite(v)}
    hparam_metrics = {
        "hparams/best_val_mse": best_val_mse,
        "hparams/test_mse": test["mse"],
        "hparams/test_nmse": test["nmse"],
        "hparams/test_violation_rate": test["violation_rate"],
        **{f"hparams/test_{key}": test.get(key) for key in CONTROL_HPARAM_METRICS},
    }
    hparam_metrics = {key: v for key, v in hparam_metrics.items() if v is not None and math.isfinite(v)}
    for logger in loggers:
        logger.log_metrics(scalars, step=step)
        if hasattr(logger, "log_hyperparams"):  # TensorBoard's HPARAMS tab compares a sweep's runs
            logger.log_hyperparams(hyperparameters(cfg), metrics=hparam_metrics)
        logger.finalize("success")


def write_results(m: Member, datamodule: ContactDataModule, test: dict, trained: dict, t_start: float) -> dict:
    """Write and log ``results.json`` of one run: what it is, its data, ``trained`` (how it trained), ``test``."""
    results = {
        "status": "ok",
        "format_version": RESULTS_FORMAT_VERSION,
        "config_hash": m.config_hash,
        "scenario": m.cfg.scenario.name,
        "regime": m.cfg.regime.regime,  # conf/regime/<name>.yaml, merged onto every env of the scenario
        "excitation": OmegaConf.select(m.cfg, "excitation.name", default="none"),  # torque dither in the data
        "prior_error": OmegaConf.select(m.cfg, "model.prior.error", default=None),  # a structured model's prior
        "train_envs": list(m.cfg.scenario.train),
        "test_envs": list(m.cfg.scenario.test),
        "model": m.cfg.model.name,
        "baseline": OmegaConf.select(m.cfg, "model.baseline"),
        "projection": OmegaConf.to_container(m.cfg.model.projection) if m.cfg.model.get("projection") else None,
        "protocol": OmegaConf.select(m.cfg, "protocol.name", default="paper"),  # conf/protocol: paper | budget
        "penalty": {
            "used": bool(m.cfg.model.use_penalty),
            "kind": m.cfg.model.loss.penalty,
            "second_order": m.cfg.model.loss.second_order,
        },
        "lambda_schedule": {"name": m.cfg.lambda_schedule.name, **schedule_params(m.cfg)},
        "seed": m.cfg.seed,
        "split_seed": m.cfg.data.split_seed,
        "holdout": m.cfg.scenario.get("holdout", "random"),  # how the trained-on envs' test trajectories are chosen
        "train_trajectories": m.cfg.data.get("train_trajectories"),  # per trained-on env; None: all non-test ones
        "n_trajectories": _n_trajectories(datamodule),
        # report scenario -> test envs (conf/scenario/*_and_transfer.yaml); None: the scenario itself
        "cells": OmegaConf.to_container(m.cfg.scenario.cells) if m.cfg.scenario.get("cells") else None,
        "batch_size": m.cfg.data.batch_size,
        "torch_threads": torch.get_num_threads(),
        "dataset_hashes": datamodule.hashes,
        "n_samples": {part: int(t["x"].shape[0]) for part, t in datamodule.parts.items()},
        **trained,
        "wall_time_s": time.perf_counter() - t_start,
        "test": test,
    }
    results = m.run_dir.write_results(results)
    _log_result(results, test, m)
    return results


def _n_trajectories(datamodule: ContactDataModule) -> dict[str, int]:
    return {
        part: int(sum(len(getattr(datamodule.splits[env], part)) for env in envs))
        for part, envs in (
            ("train", datamodule.train_envs),
            ("val", datamodule.train_envs),
            ("test", datamodule.test_envs),
        )
    }


def _log_result(results: dict, test: dict, m: Member) -> None:
    log.info(
        "%s/%s seed %s: test mse %.4g, nmse %.4g (pooled %.4g), tip acc %.4g m/s^2, tau Jacobian error %.4g, "
        "off-path nmse %.4g, violation rate %s, %d epochs (best %s), %s -> %s",
        results["scenario"],
        results["model"],
        results["seed"],
        test["mse"],
        test["nmse"],
        test.get("nmse_pooled", math.nan),
        test.get("tip_acc_rms", math.nan),
        test.get("tau_jacobian_error", math.nan),
        test.get("off_path_nmse", math.nan),
        test["violation_rate"],
        results["epochs_run"],
        results["best_epoch"],
        format_duration(results["wall_time_s"]),
        m.out_dir,
    )
