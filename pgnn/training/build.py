"""Building the Lightning objects from configs: ``build`` (a module and data module for your own script),
and a group's data module, module, callbacks and trainer for pgnn's training."""

from __future__ import annotations

import pathlib
from typing import Any

import hydra
import lightning.pytorch as L
from omegaconf import DictConfig, OmegaConf

from pgnn.callbacks.figures import TestTrajectoryFigure
from pgnn.callbacks.members import CheckpointRule, MemberIO, Members, StoppingRule
from pgnn.callbacks.progress import ProgressLog
from pgnn.callbacks.throughput import Throughput
from pgnn.data.datamodule import ContactDataModule
from pgnn.errors import ConfigError
from pgnn.modules.member_group import MemberGroup
from pgnn.modules.member_settings import MemberSpec
from pgnn.training.checks import (
    adam_settings,
    build_schedule,
    check_config,
    check_net_fits_data,
    check_precision,
    schedule_params,
)
from pgnn.training.job import Member

# callbacks.* entries pgnn applies per member (pgnn.callbacks.members); any other entry with a
# _target_ is a Lightning callback of the process that trains the group
_MEMBER_CALLBACKS = ("early_stopping", "model_checkpoint", "test_figure", "progress_log")


def build_datamodule(cfg: DictConfig) -> ContactDataModule:
    """The scenario's data module (splits are checked here, before any data is loaded)."""
    return ContactDataModule(
        envs=cfg.scenario.envs,
        train=list(cfg.scenario.train),
        test=list(cfg.scenario.test),
        data_dir=hydra.utils.to_absolute_path(str(cfg.paths.data_dir)),  # the original cwd's, also with chdir
        workers=cfg.workers,
        batch_size=cfg.data.batch_size,
        eval_batch_size=cfg.data.eval_batch_size,
        split_seed=cfg.data.split_seed,
        test_fraction=cfg.data.test_fraction,
        val_fraction=cfg.data.val_fraction,
        holdout=cfg.scenario.get("holdout", "random"),
        train_trajectories=cfg.data.get("train_trajectories"),
        shuffle_seeds=[cfg.seed if cfg.seed is not None else 0],
        steps_per_block=cfg.data.steps_per_block,
        prior=model_prior(cfg) if OmegaConf.select(cfg, "model.structure") else None,
    )


def model_prior(cfg: DictConfig) -> dict | None:
    """The model's rigid-body prior, ``{"error": ε, "seed": s}`` (``model.prior``); None for a model without one.

    The prior's wall (``model.prior.wall_hz``) is a member's setting (``MemberSpec.wall_hz``), not the prior's.
    """
    prior = OmegaConf.select(cfg, "model.prior")
    if prior is None:
        return None
    return {"error": float(prior.error), "seed": int(prior.seed)}


def build(cfg: DictConfig) -> tuple[MemberGroup, ContactDataModule]:
    """The LightningModule and LightningDataModule of a training config, for a training script of your own.

    ``cfg`` is composed from pgnn's ``conf/`` (``hydra.compose(config_name="train", overrides=[...])``).
    The config is checked and the data loaded (generated when not cached: the module's normaliser and
    the recorded dataset hashes come from it). The module is a group of one member: it works with a
    plain ``lightning.Trainer`` and Lightning's callbacks (``docs/training.md``).

    Raises:
        ConfigError: a bad setting (as ``python -m pgnn.train`` refuses it), or a baseline model
            (``model.baseline``: fitted in closed form by ``pgnn.train``, not trained by a Trainer).
    """
    check_config(cfg)
    build_schedule(cfg)
    if OmegaConf.select(cfg, "model.baseline") is not None:
        raise ConfigError(
            f"model={cfg.model.baseline} is a baseline fitted in closed form, not a LightningModule: "
            "python -m pgnn.train fits and tests it"
        )
    datamodule = build_datamodule(cfg)
    datamodule.setup("fit")
    check_net_fits_data(cfg, datamodule)
    return build_module([cfg], datamodule), datamodule


def build_module(cfgs: list[DictConfig], datamodule: ContactDataModule) -> MemberGroup:
    """The runs of ``cfgs`` (one group: ``member_group_key``) as one ``MemberGroup``, with the data's normaliser.

    ``datamodule`` is set up (its normaliser and hashes are the training data's). Each network is
    initialised from its member's seed (seed 0 is a seed), whatever was drawn before.
    """
    cfg = cfgs[0]
    module = MemberGroup(
        net=OmegaConf.to_container(cfg.model.net, resolve=True),
        members=[_member_spec(c) for c in cfgs],
        optimizer=adam_settings(cfg),
        batch_size=cfg.data.batch_size,
        compile_step=OmegaConf.select(cfg, "trainer.compile", default=True),
        dataset_hashes={env: datamodule.hashes[env] for env in cfg.scenario.train},
        structure=OmegaConf.select(cfg, "model.structure"),
        prior=model_prior(cfg) if OmegaConf.select(cfg, "model.structure") else None,
    )
    module.normaliser.load_state_dict(datamodule.normaliser.state_dict())
    datamodule.shuffle_seeds = [spec.draw_seed for spec in module.specs]
    return module


def _member_spec(cfg: DictConfig) -> MemberSpec:
    projection = OmegaConf.select(cfg, "model.projection")
    wall_hz = OmegaConf.select(cfg, "model.prior.wall_hz")
    return MemberSpec(
        use_penalty=bool(cfg.model.use_penalty),
        penalty=cfg.model.loss.penalty,
        second_order=bool(cfg.model.loss.second_order),
        projection=None if projection is None else str(projection.metric),
        projection_warm_start=0 if projection is None else int(projection.warm_start_epochs),
        lambda_schedule=schedule_params(cfg) if cfg.model.use_penalty else None,
        seed=cfg.seed,
        wall_hz=None if wall_hz is None else float(wall_hz),
    )


def build_loggers(members: list[Member]) -> list[list[Any]]:
    """Each member's own loggers (``logger.*``)."""
    return [
        [hydra.utils.instantiate(c) for c in (m.cfg.get("logger") or {}).values() if c is not None] for m in members
    ]


def build_callbacks(members: list[Member], loggers: list[list[Any]]) -> tuple[list[L.Callback], Members, Throughput]:
    """The group's callbacks: the members' stopping and checkpoints, progress, throughput, figure.

    Returns:
        (every callback, in order; the ``Members`` callback; the ``Throughput`` callback).
    """
    cfg = members[0].cfg
    stopping, checkpointing = _member_rules(cfg)
    io = [MemberIO(_checkpoint_dir(m), own, str(m.out_dir)) for m, own in zip(members, loggers, strict=True)]
    members_cb = Members(io=io, stopping=stopping, checkpointing=checkpointing)
    throughput = Throughput()
    callbacks: list[L.Callback] = [members_cb]
    if OmegaConf.select(cfg, "callbacks.progress_log") is not None:
        callbacks.append(ProgressLog(members=members_cb))
    callbacks.append(throughput)
    figure = OmegaConf.select(cfg, "callbacks.test_figure")
    if figure is not None:
        callbacks.append(
            TestTrajectoryFigure(
                filename=figure.get("filename"), output_dirs=[m.out_dir for m in members], loggers=loggers
            )
        )
    for name, c in (cfg.get("callbacks") or {}).items():
        if name not in _MEMBER_CALLBACKS and c is not None:
            callbacks.append(hydra.utils.instantiate(c))
    return callbacks, members_cb, throughput


def _member_rules(cfg: DictConfig) -> tuple[StoppingRule | None, CheckpointRule | None]:
    stopping = OmegaConf.select(cfg, "callbacks.early_stopping")
    checkpointing = OmegaConf.select(cfg, "callbacks.model_checkpoint")
    stop = None
    if stopping is not None:
        stop = StoppingRule(
            monitor=str(stopping.get("monitor", "val/mse")),
            mode=str(stopping.get("mode", "min")),
            patience=int(stopping.patience),
            min_delta=float(stopping.get("min_delta", 0.0)),
        )
    ckpt = None
    if checkpointing is not None:
        ckpt = CheckpointRule(
            filename=str(checkpointing.get("filename", "best-{epoch:03d}")),
            monitor=str(checkpointing.get("monitor", "val/mse")),
            mode=str(checkpointing.get("mode", "min")),
            save_last=bool(checkpointing.get("save_last", True)),
        )
    return stop, ckpt


def _checkpoint_dir(m: Member) -> pathlib.Path | None:
    if OmegaConf.select(m.cfg, "callbacks.model_checkpoint") is None:
        return None
    if m.resume is not None:  # keep writing into the resumed run's checkpoint dir, as its best path is there
        return pathlib.Path(m.resume).resolve().parent
    return pathlib.Path(m.cfg.callbacks.model_checkpoint.dirpath)


def build_trainer(cfg: DictConfig, callbacks: list[L.Callback]) -> L.Trainer:
    """The Lightning trainer of ``trainer.*``; the members' loggers and checkpoints are pgnn's own."""
    trainer_cfg = OmegaConf.to_container(cfg.trainer, resolve=True)
    trainer_cfg.pop("compile", None)  # pgnn's own setting (the member step), not a Trainer argument
    trainer_cfg["enable_checkpointing"] = False  # each member's checkpoints are written by Members
    trainer: L.Trainer = hydra.utils.instantiate(trainer_cfg, callbacks=callbacks, logger=False)
    check_precision(trainer)
    return trainer
