"""Training a group: runs that share a ``member_group_key`` trained as one stacked model, each into its own directory.

A single run (``train``) is a group of one: the same training, checkpoints and results.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import time
from typing import Any

import lightning.pytorch as L
import torch
from omegaconf import DictConfig, OmegaConf

from pgnn.callbacks.members import Members
from pgnn.data.datamodule import ContactDataModule
from pgnn.errors import ConfigError, NonFiniteLossError
from pgnn.modules.baselines import baseline_test_outputs
from pgnn.modules.checkpoint import merge_member_checkpoints, read_checkpoint, write_checkpoint
from pgnn.modules.dynamics_module import DynamicsModule
from pgnn.modules.member_group import MemberGroup
from pgnn.modules.predictors import baseline_predict, network_predictor
from pgnn.training.build import (
    build_callbacks,
    build_datamodule,
    build_loggers,
    build_module,
    build_trainer,
    model_prior,
)
from pgnn.training.checks import build_schedule, check_config, check_net_fits_data
from pgnn.training.control import ControlTruth
from pgnn.training.identity import member_group_key, run_config_hash
from pgnn.training.job import Member, claim
from pgnn.training.logs import log_data, log_run
from pgnn.training.record import (
    NO_TRAINING_STEP,
    log_test_scores,
    trained_summary,
    with_env_names,
    write_results,
)

Outcome = dict[str, Any] | Exception


def train(cfg: DictConfig) -> tuple[dict[str, Any], dict[str, Any]]:
    """Fit on the scenario's train envs, early-stop on val MSE, test the best checkpoint, write results.

    A group of one member (``train_group``): the same training, checkpoints and results.

    Returns:
        (results, objects): the ``results.json`` content and the trainer, module (the group), datamodule.

    Raises:
        ConfigError: bad config, before training starts.
        NonFiniteLossError: the loss became NaN/inf (no results.json is written).
    """
    outcomes, objects = _train_group([cfg])
    if isinstance(outcomes[0], Exception):
        raise outcomes[0]
    return outcomes[0], objects


def train_group(cfgs: list[DictConfig]) -> list[Outcome]:
    """Train runs that share a ``member_group_key`` as one stacked group; each writes its own directory.

    Each run's slot holds its ``results.json`` content (or ``{"status": "busy", ...}`` when another
    process trains it), or the exception that ended it alone (``ConfigError``, ``NonFiniteLossError``,
    ``CheckpointError``); the others are unaffected. An error of the whole group (the data cannot be
    generated, ...) is raised.
    """
    return _train_group(cfgs)[0]


def _train_group(cfgs: list[DictConfig]) -> tuple[list[Outcome], dict[str, Any]]:
    t_start = time.perf_counter()
    keys = {member_group_key(cfg) for cfg in cfgs}
    if len(keys) > 1:
        raise ValueError(f"runs of {len(keys)} different groups given to train_members")
    outcomes: list[Outcome | None] = [None] * len(cfgs)
    members = _checked_members(cfgs, outcomes)
    if not members:
        return outcomes, {}
    first = members[0].cfg
    if first.get("torch_threads") is not None:
        torch.set_num_threads(first.torch_threads)
    try:
        datamodule = build_datamodule(first)  # checks the data settings before any directory is made
    except ConfigError as err:
        for m in members:
            outcomes[m.index] = err
        return outcomes, {}
    objects: dict[str, Any] = {}
    with contextlib.ExitStack() as held:
        pending = []
        for m in members:
            outcome = claim(m, held)
            if outcome is None:
                pending.append(m)
            else:
                outcomes[m.index] = outcome
        if pending:
            objects = _train_pending(pending, datamodule, outcomes, t_start)
    return outcomes, objects


def _checked_members(cfgs: list[DictConfig], outcomes: list[Outcome | None]) -> list[Member]:
    """The runs whose configs pass the checks; the others' slots in ``outcomes`` get their ConfigError."""
    members = []
    for index, cfg in enumerate(cfgs):
        try:
            check_config(cfg)
            build_schedule(cfg)
            if cfg.resume is not None:
                read_checkpoint(cfg.resume)  # a missing or truncated file fails here, naming it
        except ConfigError as err:
            outcomes[index] = err
            continue
        members.append(Member(index, cfg, pathlib.Path(cfg.output_dir), run_config_hash(cfg)))
    return members


def _train_pending(
    pending: list[Member], datamodule: ContactDataModule, outcomes: list[Outcome | None], t_start: float
) -> dict[str, Any]:
    """Load the data and train (or fit the baselines of) the members claimed; their outcomes into ``outcomes``."""
    for m in pending:
        log_run(m)
        m.run_dir.write_attempt(m.config_hash)
    first = pending[0].cfg
    try:
        datamodule.setup("fit")  # loads or generates the data; the module needs the train statistics
        log_data(datamodule)
        check_net_fits_data(first, datamodule)
    except ConfigError as err:
        for m in pending:
            outcomes[m.index] = err
        return {}
    if OmegaConf.select(first, "model.baseline") is not None:
        authority = ControlTruth(datamodule)  # MuJoCo's side of the test metrics, shared by the members
        for m in pending:
            outcomes[m.index] = _test_baseline(m, datamodule, authority, t_start)
        return {}
    # members continue in lockstep: those resuming from one epoch together, the new ones together
    by_epoch: dict[int | None, list[Member]] = {}
    for m in pending:
        by_epoch.setdefault(m.resume_epoch, []).append(m)
    objects: dict[str, Any] = {}
    for part in by_epoch.values():
        results, objects = _fit_and_test(part, datamodule, t_start)
        for m, outcome in zip(part, results, strict=True):
            outcomes[m.index] = outcome
    return objects


def _test_baseline(m: Member, datamodule: ContactDataModule, authority: ControlTruth, t_start: float) -> dict:
    """Fit and test a baseline model (``model.baseline``: constant, linear, rigid_body): nothing is trained."""
    name, prior = m.cfg.model.baseline, model_prior(m.cfg)  # rigid_body's may be wrong (model.prior.error)
    scores = authority.score(
        baseline_test_outputs(name, datamodule, prior=prior),
        lambda env, scene: baseline_predict(name, datamodule, env=env, prior=prior),
        second_order=False,  # as fit_and_test_baseline scores a baseline
    )
    test = with_env_names(scores, datamodule.env_names)
    trained = trained_summary(
        record=None, step=NO_TRAINING_STEP, throughput=None, member_dirs=[str(m.out_dir)], resumed_from=None
    )
    return write_results(m, datamodule, test, trained, t_start)


def _fit_and_test(
    members: list[Member], datamodule: ContactDataModule, t_start: float
) -> tuple[list[Outcome], dict[str, Any]]:
    """Train ``members`` as one stacked group (all new, or all resuming from one epoch), test, write results."""
    module = build_module([m.cfg for m in members], datamodule)
    loggers = build_loggers(members)
    callbacks, members_cb, throughput = build_callbacks(members, loggers)
    trainer = build_trainer(members[0].cfg, callbacks)
    _fit(trainer, module, datamodule, members, members_cb)
    records = members_cb.records
    for k, record in enumerate(records):
        if record.failure is None and record.best_path:  # test the best epoch's weights
            module.load_member_weights(k, read_checkpoint(record.best_path)["state_dict"])
    trainer.test(module, datamodule=datamodule, verbose=False)

    step = {
        "kind": module.step.kind,
        "fallback_reason": module.step.fallback_reason,
        "compile_s": module.step.compile_seconds,
    }
    member_dirs = [str(other.out_dir) for other in members]
    authority = ControlTruth(datamodule) if any(r.failure is None for r in records) else None
    outcomes: list[Outcome] = []
    for k, (m, record) in enumerate(zip(members, records, strict=True)):
        if record.failure is not None:
            outcomes.append(NonFiniteLossError(record.failure))
            continue
        network = DynamicsModule.from_group(module, k)
        scores = authority.score(
            module.test_outputs[k],
            lambda env, scene, network=network: network_predictor(network, scene),
            second_order=module.specs[k].second_order,
        )
        test = with_env_names(scores, datamodule.env_names)
        log_test_scores(loggers[k], m.cfg, test, record.checkpoint_score, step=trainer.current_epoch)
        trained = trained_summary(
            record=record, step=step, throughput=throughput, member_dirs=member_dirs, resumed_from=m.resume
        )
        outcomes.append(write_results(m, datamodule, test, trained, t_start))
    return outcomes, {"trainer": trainer, "module": module, "datamodule": datamodule}


def _fit(
    trainer: L.Trainer, module: MemberGroup, datamodule: ContactDataModule, members: list[Member], members_cb: Members
) -> None:
    """``trainer.fit``, from the members' merged ``last.ckpt`` files when they resume."""
    resume_file = None
    if members[0].resume is not None:
        merged = merge_member_checkpoints([read_checkpoint(m.resume) for m in members], members_cb.state_key)
        resume_file = pathlib.Path(members[0].resume).with_name(f".group-resume-{os.getpid()}.ckpt")
        write_checkpoint(merged, resume_file)
    try:
        trainer.fit(module, datamodule=datamodule, ckpt_path=str(resume_file) if resume_file else None)
    finally:
        if resume_file is not None:
            resume_file.unlink(missing_ok=True)
