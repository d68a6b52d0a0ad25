"""Building a group's Lightning objects from the members' configs: data module, module, callbacks, trainer."""

from __future__ import annotations

import pathlib
from typing import Any

import hydra
import lightning.pytorch as L
from omegaconf import DictConfig, OmegaConf

from pgnn.callbacks.figures import TestTrajectoryFigure
from pgnn.callbacks.lambda_schedule import LambdaSchedules
from pgnn.callbacks.members import CheckpointRule, MemberIO, Members, StoppingRule
from pgnn.callbacks.progress import ProgressLog
from pgnn.callbacks.throughput import Throughput
from pgnn.data.datamodule import ContactDataModule
from pgnn.modules.member_group import MemberGroup
from pgnn.modules.member_settings import MemberSpec
from pgnn.training.checks import adam_settings, check_precision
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
        data_dir=cfg.paths.data_dir,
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
    )


def build_module(members: list[Member], datamodule: ContactDataModule) -> MemberGroup:
    """The members' networks stacked into one ``MemberGroup``, with the data's normaliser (after ``setup``).

    Each network is initialised from its member's seed (seed 0 is a seed), after data loading, so a
    cached and a generated dataset agree.
    """
    cfg = members[0].cfg
    nets, specs = [], []
    for m in members:
        if m.cfg.seed is not None:
            L.seed_everything(m.cfg.seed, workers=True, verbose=False)
        nets.append(hydra.utils.instantiate(m.cfg.model.net))
        specs.append(_member_spec(m, datamodule))
    module = MemberGroup(
        nets=nets,
        specs=specs,
        adam=adam_settings(cfg),
        batch_size=cfg.data.batch_size,
        compile_step=OmegaConf.select(cfg, "trainer.compile", default=True),
    )
    module.normaliser.load_state_dict(datamodule.normaliser.state_dict())
    datamodule.shuffle_seeds = [m.cfg.seed if m.cfg.seed is not None else 0 for m in members]
    return module


def _member_spec(m: Member, datamodule: ContactDataModule) -> MemberSpec:
    projection = OmegaConf.select(m.cfg, "model.projection")
    return MemberSpec(
        use_penalty=bool(m.cfg.model.use_penalty),
        penalty=m.cfg.model.loss.penalty,
        second_order=bool(m.cfg.model.loss.second_order),
        projection=None if projection is None else str(projection.metric),
        projection_warm_start=0 if projection is None else int(projection.warm_start_epochs),
        adaptive=_adaptive_settings(m.schedule) if m.cfg.model.use_penalty else None,
        seed=m.cfg.seed if m.cfg.seed is not None else 0,
        hparams={
            "projection": None if projection is None else str(projection.metric),
            "use_penalty": bool(m.cfg.model.use_penalty),
            "lambda_imp": float(m.schedule(0)),
            "penalty": m.cfg.model.loss.penalty,
            "second_order": bool(m.cfg.model.loss.second_order),
            "net_cfg": OmegaConf.to_container(m.cfg.model.net, resolve=True),
            "batch_size": int(m.cfg.data.batch_size),
            "dataset_hashes": {env: datamodule.hashes[env] for env in m.cfg.scenario.train},
        },
    )


def _adaptive_settings(schedule: Any) -> dict | None:
    """An adaptive λ schedule's settings for the member step (None for a schedule of the epoch alone)."""
    kind = getattr(schedule, "adaptive", None)
    if kind is None:
        return None
    names = (
        ("start", "alpha", "update_every") if kind == "annealing" else ("start", "alpha", "temperature", "expected_rho")
    )
    return {"kind": kind, **{name: getattr(schedule, name) for name in names}}


def build_loggers(members: list[Member]) -> list[list[Any]]:
    """Each member's own loggers (``logger.*``)."""
    return [
        [hydra.utils.instantiate(c) for c in (m.cfg.get("logger") or {}).values() if c is not None] for m in members
    ]


def build_callbacks(members: list[Member], loggers: list[list[Any]]) -> tuple[list[L.Callback], Members, Throughput]:
    """The group's callbacks: λ schedules, the members' stopping and checkpoints, progress, throughput, figure.

    Returns:
        (every callback, in order; the ``Members`` callback; the ``Throughput`` callback).
    """
    cfg = members[0].cfg
    stopping, checkpointing = _member_rules(cfg)
    io = [MemberIO(_checkpoint_dir(m), own, str(m.out_dir)) for m, own in zip(members, loggers, strict=True)]
    members_cb = Members(io=io, stopping=stopping, checkpointing=checkpointing)
    throughput = Throughput()
    callbacks: list[L.Callback] = [LambdaSchedules([m.schedule if m.cfg.model.use_penalty else None for m in members])]
    callbacks.append(members_cb)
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
