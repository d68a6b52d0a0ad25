"""Train and test one model on one scenario: ``python -m pgnn.train [scenario=...] [model=...] [-m ...]``.

``train(cfg)`` is a plain function (tests call it on a composed config); ``main`` is the
thin Hydra entry point. A run leaves TensorBoard logs, checkpoints, a test figure and
``results.json`` (written last and atomically, only when the run succeeded) in its directory.
"""

from __future__ import annotations

import contextlib
import datetime
import functools
import hashlib
import json
import logging
import math
import os
import pathlib
import secrets
import shutil
import sys
import time
from dataclasses import dataclass
from typing import Any

import hydra
import lightning.pytorch as L
import torch
from hydra.errors import InstantiationException
from omegaconf import DictConfig, OmegaConf

from pgnn import locks
from pgnn.atomic import write_json_atomic
from pgnn.callbacks.figures import TestTrajectoryFigure
from pgnn.callbacks.lambda_schedule import LambdaSchedules
from pgnn.callbacks.members import CheckpointRule, MemberIO, Members, StoppingRule
from pgnn.callbacks.progress import ProgressLog, format_duration
from pgnn.callbacks.throughput import Throughput
from pgnn.data.datamodule import ContactDataModule
from pgnn.errors import ConfigError, NonFiniteLossError
from pgnn.modules import losses
from pgnn.modules.baselines import BASELINES, fit_and_test_baseline
from pgnn.modules.checkpoint import merge_member_checkpoints, read_checkpoint, write_checkpoint
from pgnn.modules.member_group import ADAM_FIXED, AdamSettings, MemberGroup, MemberSpec
from pgnn.reporting.collect import RESULTS_FORMAT_VERSION

RESULTS_FILE = "results.json"
ATTEMPT_FILE = "attempt.json"  # the config hash of a run that started here, for resuming a killed sweep
LOCK_FILE = "train.lock"  # held while a process trains in the directory
_NOT_RESULT_SETTINGS = ("hydra", "output_dir", "resume", "workers", "paths")  # where/how, not what
# callbacks.* entries pgnn applies per member (pgnn.callbacks.members); any other entry with a
# _target_ is a Lightning callback of the process that trains the group
_MEMBER_CALLBACKS = ("early_stopping", "model_checkpoint", "test_figure", "progress_log")
_MONITORED = ("val/mse", "val/l_imp", "val/violation_rate")

log = logging.getLogger(__name__)


def run_config_hash(cfg: DictConfig) -> str:
    """Hash of everything that determines a run's result (not where it writes, nor how data is generated)."""
    resolved = {
        key: OmegaConf.to_container(cfg[key], resolve=True) if OmegaConf.is_config(cfg[key]) else cfg[key]
        for key in cfg
        if key not in _NOT_RESULT_SETTINGS
    }
    return hashlib.sha256(json.dumps(resolved, sort_keys=True, default=str).encode()).hexdigest()[:16]


# What members of one group may differ in: they share everything else (training data, split,
# network, optimiser, batch size, epoch cap, early stopping) and train as one stacked model.
MEMBER_SETTINGS = (
    "seed",
    "model.name",
    "model.use_penalty",
    "model.loss",
    "model.projection",
    "lambda_schedule",
    "lambda_imp",
)


def member_group_key(cfg: DictConfig) -> str:
    """Runs with equal keys can be trained together as members of one group (``train_members``)."""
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


def train_members(cfgs: list[DictConfig]) -> list[dict[str, Any] | Exception]:
    """Train runs that share a ``member_group_key`` as one stacked group; each writes its own directory.

    Each run's slot holds its ``results.json`` content (or ``{"status": "busy", ...}`` when another
    process trains it), or the exception that ended it alone (``ConfigError``, ``NonFiniteLossError``,
    ``CheckpointError``); the others are unaffected. An error of the whole group (the data cannot be
    generated, ...) is raised.
    """
    return _train_group(cfgs)[0]


def finished_results(out_dir: pathlib.Path, config_hash: str) -> dict | None:
    """The results of a run that already finished in ``out_dir`` with the same config, else None."""
    try:
        results = json.loads((out_dir / RESULTS_FILE).read_text())
    except (OSError, ValueError):
        return None
    same = results.get("config_hash") == config_hash and results.get("format_version") == RESULTS_FORMAT_VERSION
    return results if same and results.get("status") == "ok" else None


def previous_attempt(out_dir: pathlib.Path, config_hash: str) -> str | None:
    """``last.ckpt`` of an interrupted attempt of the same config in ``out_dir`` (a killed sweep job)."""
    try:
        attempt = json.loads((out_dir / ATTEMPT_FILE).read_text())
    except (OSError, ValueError):
        return None
    last = out_dir / "checkpoints" / "last.ckpt"
    return str(last) if attempt.get("config_hash") == config_hash and last.is_file() else None


def run_id() -> str:
    """A new id for a run or sweep directory: time, pid and a random suffix."""
    return f"{datetime.datetime.now():%Y-%m-%d_%H-%M-%S}_{os.getpid()}{secrets.token_hex(2)}"


# use_cache: the value is stored in the config the first time it is resolved, and Hydra's
# launchers copy that cache into every job's config (also into joblib and submitit worker
# processes), so every resolution of hydra.run.dir / hydra.sweep.dir of one launch agrees.
if not OmegaConf.has_resolver("pgnn_run_id"):
    OmegaConf.register_new_resolver("pgnn_run_id", run_id, use_cache=True)


def _int_at_least(cfg: DictConfig, key: str, minimum: int) -> int:
    value = OmegaConf.select(cfg, key)
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ConfigError(f"{key} = {value!r} is invalid: must be an integer >= {minimum}")
    return value


def check_config(cfg: DictConfig) -> None:
    """Reject user-fixable config errors before any data is generated or training starts.

    Raises:
        ConfigError: naming the key, the value and what is allowed.
    """
    _int_at_least(cfg, "data.batch_size", 1)
    _int_at_least(cfg, "data.eval_batch_size", 1)
    _int_at_least(cfg, "data.steps_per_block", 1)
    _int_at_least(cfg, "workers", 1)
    _int_at_least(cfg, "trainer.max_epochs", 1)
    if OmegaConf.select(cfg, "callbacks.early_stopping") is not None:
        _int_at_least(cfg, "callbacks.early_stopping.patience", 0)
    if cfg.seed is not None:
        _int_at_least(cfg, "seed", 0)
    if cfg.get("torch_threads") is not None:
        _int_at_least(cfg, "torch_threads", 1)
    if cfg.model.loss.penalty not in losses.PENALTIES:
        raise ConfigError(
            f"model.loss.penalty = {cfg.model.loss.penalty!r} is invalid: allowed {list(losses.PENALTIES)}"
        )
    if not isinstance(cfg.model.loss.second_order, bool):
        raise ConfigError(f"model.loss.second_order = {cfg.model.loss.second_order!r} is invalid: true or false")
    projection = OmegaConf.select(cfg, "model.projection")
    if projection is not None:
        if projection.get("metric") not in ("mass", "euclidean"):
            raise ConfigError(f"model.projection.metric = {projection.get('metric')!r} is invalid: mass or euclidean")
        _int_at_least(cfg, "model.projection.warm_start_epochs", 0)
    baseline = OmegaConf.select(cfg, "model.baseline")
    if baseline is not None and baseline not in BASELINES:
        raise ConfigError(f"model.baseline = {baseline!r} is invalid: allowed {list(BASELINES)} or null")
    if not isinstance(OmegaConf.select(cfg, "trainer.compile", default=True), bool):
        raise ConfigError(f"trainer.compile = {cfg.trainer.compile!r} is invalid: true or false")
    for key in ("early_stopping", "model_checkpoint"):
        node = OmegaConf.select(cfg, f"callbacks.{key}")
        if node is None:
            continue
        if node.get("mode", "min") not in ("min", "max"):
            raise ConfigError(f"callbacks.{key}.mode = {node.mode!r} is invalid: min or max")
        if node.get("monitor", "val/mse") not in _MONITORED:
            raise ConfigError(f"callbacks.{key}.monitor = {node.monitor!r} is invalid: allowed {list(_MONITORED)}")


def schedule_params(cfg: DictConfig) -> dict[str, Any]:
    """The λ schedule's config without its name (what ``instantiate`` receives)."""
    params = OmegaConf.to_container(cfg.lambda_schedule, resolve=True)
    params.pop("name", None)
    return params


def build_schedule(cfg: DictConfig):
    """Instantiate the λ schedule; its constructor validates the parameters (ConfigError, unwrapped)."""
    try:
        return hydra.utils.instantiate(schedule_params(cfg))
    except InstantiationException as err:
        if isinstance(err.__cause__, ConfigError):
            raise err.__cause__ from None
        raise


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


def adam_settings(cfg: DictConfig) -> AdamSettings:
    """``model.optimizer`` as the member step's Adam settings.

    Raises:
        ConfigError: another optimiser, or an Adam option the member step does not implement.
    """
    try:
        factory = hydra.utils.instantiate(cfg.model.optimizer)
    except InstantiationException as err:
        raise ConfigError(f"model.optimizer cannot be built: {err}") from None
    func = factory.func if isinstance(factory, functools.partial) else factory
    if func is not torch.optim.Adam:
        raise ConfigError(
            f"model.optimizer = {getattr(func, '__qualname__', func)!r} is invalid: the training step implements "
            "torch.optim.Adam only"
        )
    options = dict(factory.keywords) if isinstance(factory, functools.partial) else {}
    for key, default in ADAM_FIXED.items():
        if options.pop(key, default) != default:
            raise ConfigError(f"model.optimizer.{key} = {cfg.model.optimizer[key]!r} is invalid: only {default!r}")
    unknown = set(options) - {"lr", "betas", "eps", "foreach", "capturable", "fused"}
    if unknown:
        raise ConfigError(f"model.optimizer: {sorted(unknown)} are not supported (lr, betas, eps are)")
    betas = tuple(float(b) for b in options.get("betas", (0.9, 0.999)))
    return AdamSettings(lr=float(options.get("lr", 1e-3)), betas=betas, eps=float(options.get("eps", 1e-8)))


def train(cfg: DictConfig) -> tuple[dict[str, Any], dict[str, Any]]:
    """Fit on the scenario's train envs, early-stop on val MSE, test the best checkpoint, write results.

    A group of one member (``train_members``): the same training, checkpoints and results.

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


@dataclass
class _Member:
    """One run of a group being trained."""

    index: int  # in the caller's list
    cfg: DictConfig
    out_dir: pathlib.Path
    config_hash: str
    schedule: Any
    resume: str | None = None
    resume_epoch: int | None = None


def _train_group(cfgs: list[DictConfig]) -> tuple[list[dict[str, Any] | Exception], dict[str, Any]]:
    t_start = time.perf_counter()
    keys = {member_group_key(cfg) for cfg in cfgs}
    if len(keys) > 1:
        raise ValueError(f"runs of {len(keys)} different groups given to train_members")
    outcomes: list[dict[str, Any] | Exception | None] = [None] * len(cfgs)
    members: list[_Member] = []
    for index, cfg in enumerate(cfgs):
        try:
            check_config(cfg)
            schedule = build_schedule(cfg)
            adam_settings(cfg)
            if cfg.resume is not None:
                read_checkpoint(cfg.resume)  # a missing or truncated file fails here, naming it
        except ConfigError as err:
            outcomes[index] = err
            continue
        members.append(_Member(index, cfg, pathlib.Path(cfg.output_dir), run_config_hash(cfg), schedule))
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
            m.out_dir.mkdir(parents=True, exist_ok=True)
            try:
                held.enter_context(locks.exclusive(m.out_dir / LOCK_FILE, wait=False))
            except locks.LockHeld as busy:
                log.warning(
                    "skipping %s: another process is training this job (pid %s on %s since %s); its files were not "
                    "touched",
                    m.out_dir,
                    busy.holder.get("pid", "?"),
                    busy.holder.get("host", "?"),
                    busy.holder.get("since", "?"),
                )
                outcomes[m.index] = {"status": "busy", "held_by": busy.holder}
                continue
            finished = finished_results(m.out_dir, m.config_hash)
            if finished is not None:
                log.info("skipping %s: it already finished with this config", m.out_dir)
                outcomes[m.index] = finished
                continue
            try:
                m.resume = m.cfg.resume if m.cfg.resume is not None else previous_attempt(m.out_dir, m.config_hash)
                if m.resume is not None:
                    m.resume_epoch = int(read_checkpoint(m.resume)["epoch"])  # a bad file fails here, naming it
                    log.info("resuming %s from %s", m.out_dir, m.resume)
            except Exception as err:  # CheckpointError: this member alone
                outcomes[m.index] = err
                continue
            pending.append(m)
        if not pending:
            return outcomes, {}
        for m in pending:
            log.info(
                "run: scenario %s (train %s, test %s), model %s, λ schedule %s, seed %s -> %s",
                m.cfg.scenario.name,
                ", ".join(m.cfg.scenario.train),
                ", ".join(m.cfg.scenario.test),
                m.cfg.model.name,
                m.cfg.lambda_schedule.name if m.cfg.model.use_penalty else "none",
                m.cfg.seed,
                m.out_dir,
            )
            write_json_atomic(m.out_dir / ATTEMPT_FILE, {"config_hash": m.config_hash})
        try:
            _load_data(first, datamodule)
        except ConfigError as err:
            for m in pending:
                outcomes[m.index] = err
            return outcomes, {}
        # members continue in lockstep: those resuming from one epoch together, the new ones together
        by_epoch: dict[int | None, list[_Member]] = {}
        for m in pending:
            by_epoch.setdefault(m.resume_epoch, []).append(m)
        if OmegaConf.select(first, "model.baseline") is not None:
            by_epoch = {}
            for m, outcome in zip(pending, _test_baselines(pending, datamodule, t_start), strict=True):
                outcomes[m.index] = outcome
        for part in by_epoch.values():
            results, objects = _fit_and_test(part, datamodule, t_start)
            for m, outcome in zip(part, results, strict=True):
                outcomes[m.index] = outcome
    return outcomes, objects


def _load_data(cfg: DictConfig, datamodule: ContactDataModule) -> None:
    datamodule.setup("fit")  # loads or generates the data; the module needs the train statistics
    for name, dataset in datamodule.datasets.items():
        log.info("data: %s (%d samples) from %s", name, len(dataset.arrays["t"]), dataset.path)
    log.info("split: %s samples", ", ".join(f"{part} {int(t['x'].shape[0])}" for part, t in datamodule.parts.items()))
    in_dim = datamodule.parts["train"]["x"].shape[1]
    out_dim = datamodule.parts["train"]["y"].shape[1]
    if (cfg.model.net.in_dim, cfg.model.net.out_dim) != (in_dim, out_dim):
        raise ConfigError(
            f"model.net.in_dim/out_dim = {cfg.model.net.in_dim}/{cfg.model.net.out_dim} is invalid: "
            f"the data has {in_dim} inputs and {out_dim} targets"
        )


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


def _adaptive_settings(schedule) -> dict | None:
    """An adaptive λ schedule's settings for the member step (None for a schedule of the epoch alone)."""
    kind = getattr(schedule, "adaptive", None)
    if kind is None:
        return None
    names = (
        ("start", "alpha", "update_every") if kind == "annealing" else ("start", "alpha", "temperature", "expected_rho")
    )
    return {"kind": kind, **{name: getattr(schedule, name) for name in names}}


def _checkpoint_dir(m: _Member) -> pathlib.Path | None:
    if OmegaConf.select(m.cfg, "callbacks.model_checkpoint") is None:
        return None
    if m.resume is not None:  # keep writing into the resumed run's checkpoint dir, as its best path is there
        return pathlib.Path(m.resume).resolve().parent
    return pathlib.Path(m.cfg.callbacks.model_checkpoint.dirpath)


def _fit_and_test(members: list[_Member], datamodule: ContactDataModule, t_start: float):
    """Train ``members`` as one stacked group (all new, or all resuming from one epoch), test, write results."""
    cfg = members[0].cfg
    nets, specs = [], []
    for m in members:
        if m.cfg.seed is not None:  # seed 0 is a seed; after data loading, so a cached/generated dataset agree
            L.seed_everything(m.cfg.seed, workers=True, verbose=False)
        nets.append(hydra.utils.instantiate(m.cfg.model.net))
        projection = OmegaConf.select(m.cfg, "model.projection")
        specs.append(
            MemberSpec(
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
        )
    module = MemberGroup(
        nets=nets,
        specs=specs,
        adam=adam_settings(cfg),
        batch_size=cfg.data.batch_size,
        compile_step=OmegaConf.select(cfg, "trainer.compile", default=True),
    )
    module.normaliser.load_state_dict(datamodule.normaliser.state_dict())
    datamodule.shuffle_seeds = [m.cfg.seed if m.cfg.seed is not None else 0 for m in members]

    loggers = [
        [hydra.utils.instantiate(c) for c in (m.cfg.get("logger") or {}).values() if c is not None] for m in members
    ]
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
    trainer_cfg = OmegaConf.to_container(cfg.trainer, resolve=True)
    trainer_cfg.pop("compile", None)  # pgnn's own setting (the member step), not a Trainer argument
    trainer_cfg["enable_checkpointing"] = False  # each member's checkpoints are written by Members
    trainer: L.Trainer = hydra.utils.instantiate(trainer_cfg, callbacks=callbacks, logger=False)
    if str(trainer.precision) not in ("32-true", "64-true"):
        raise ConfigError(f"trainer.precision = {trainer.precision} is invalid: allowed 32-true, 64-true")

    resume_file = None
    if members[0].resume is not None:
        merged = merge_member_checkpoints([read_checkpoint(m.resume) for m in members], module, members_cb.state_key)
        resume_file = pathlib.Path(members[0].resume).with_name(f".group-resume-{os.getpid()}.ckpt")
        write_checkpoint(merged, resume_file)
    try:
        trainer.fit(module, datamodule=datamodule, ckpt_path=str(resume_file) if resume_file else None)
    finally:
        if resume_file is not None:
            resume_file.unlink(missing_ok=True)

    records = members_cb.records
    for k, record in enumerate(records):
        if record.failure is None and record.best_path:  # test the best epoch's weights
            module.load_member_weights(k, read_checkpoint(record.best_path)["state_dict"])
    trainer.test(module, datamodule=datamodule, verbose=False)

    env_names = datamodule.env_names
    outcomes: list[dict[str, Any] | Exception] = []
    for k, (m, record) in enumerate(zip(members, records, strict=True)):
        if record.failure is not None:
            outcomes.append(NonFiniteLossError(record.failure))
            continue
        test = dict(module.test_metrics[k])
        test["per_env"] = {env_names[i]: metrics for i, metrics in test.get("per_env", {}).items()}
        scalars = {f"test/{key}": v for key, v in test.items() if isinstance(v, float) and math.isfinite(v)}
        hparam_metrics = {
            "hparams/best_val_mse": record.checkpoint_score,
            "hparams/test_mse": test["mse"],
            "hparams/test_nmse": test["nmse"],
            "hparams/test_violation_rate": test["violation_rate"],
        }
        hparam_metrics = {key: v for key, v in hparam_metrics.items() if v is not None and math.isfinite(v)}
        for logger in loggers[k]:
            logger.log_metrics(scalars, step=trainer.current_epoch)
            if hasattr(logger, "log_hyperparams"):  # TensorBoard's HPARAMS tab compares a sweep's runs
                logger.log_hyperparams(hyperparameters(m.cfg), metrics=hparam_metrics)
            logger.finalize("success")
        trained = {
            "epochs_run": record.epochs_run,
            "best_epoch": record.checkpoint_epoch if record.best_path else None,  # 0-based epoch tested
            "best_val_mse": record.checkpoint_score if record.best_path else None,
            "stopped_early": record.stopped_epoch is not None,
            "resumed_from": m.resume,
            # kind compiled/eager, fallback_reason, compile_s; and the group it trained in
            "training_step": {
                "kind": module.step.kind,
                "fallback_reason": module.step.fallback_reason,
                "compile_s": module.step.compile_seconds,
            },
            "group": {
                "members": len(members),
                "member_dirs": [str(other.out_dir) for other in members],
                "member_samples_per_s": throughput.samples_per_second * len(members),
            },
            "train_time_s": throughput.seconds,
            "throughput_samples_per_s": throughput.samples_per_second,
            "throughput_per_epoch": throughput.epoch_rates,
            "checkpoint": record.best_path or "",
        }
        results = _write_results(m, datamodule, test, trained, t_start)
        outcomes.append(results)
    return outcomes, {"trainer": trainer, "module": module, "datamodule": datamodule}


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


def _write_results(m: _Member, datamodule: ContactDataModule, test: dict, trained: dict, t_start: float) -> dict:
    """Write and log ``results.json`` of one run: what it is, its data, ``trained`` (how it trained), ``test``."""
    results = {
        "status": "ok",
        "format_version": RESULTS_FORMAT_VERSION,
        "config_hash": m.config_hash,
        "scenario": m.cfg.scenario.name,
        "regime": m.cfg.regime.regime,  # conf/regime/<name>.yaml, merged onto every env of the scenario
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
        "n_trajectories": {
            part: int(sum(len(getattr(datamodule.splits[env], part)) for env in envs))
            for part, envs in (
                ("train", datamodule.train_envs),
                ("val", datamodule.train_envs),
                ("test", datamodule.test_envs),
            )
        },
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
    results = _json_safe(results)
    write_json_atomic(m.out_dir / RESULTS_FILE, results)
    log.info(
        "%s/%s seed %s: test mse %.4g, nmse %.4g, violation rate %s, %d epochs (best %s), %s -> %s",
        results["scenario"],
        results["model"],
        results["seed"],
        test["mse"],
        test["nmse"],
        test["violation_rate"],
        results["epochs_run"],
        results["best_epoch"],
        format_duration(results["wall_time_s"]),
        m.out_dir,
    )
    return results


def _test_baselines(members: list[_Member], datamodule: ContactDataModule, t_start: float) -> list[dict]:
    """Fit and test baseline models (``model.baseline``: constant, linear, rigid_body): nothing is trained."""
    outcomes = []
    for m in members:
        test = fit_and_test_baseline(m.cfg.model.baseline, datamodule)
        test["per_env"] = {datamodule.env_names[i]: metrics for i, metrics in test.get("per_env", {}).items()}
        trained = {
            "epochs_run": 0,
            "best_epoch": None,
            "best_val_mse": None,
            "stopped_early": False,
            "resumed_from": None,
            "training_step": {"kind": "none", "fallback_reason": None, "compile_s": None},
            "group": {"members": 1, "member_dirs": [str(m.out_dir)], "member_samples_per_s": None},
            "train_time_s": 0.0,
            "throughput_samples_per_s": None,
            "throughput_per_epoch": [],
            "checkpoint": "",
        }
        outcomes.append(_write_results(m, datamodule, test, trained, t_start))
    return outcomes


def _json_safe(obj: Any) -> Any:
    """NaN/inf -> None (strict JSON), recursively."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj


def remove_if_no_result(run_dir: pathlib.Path, output_root: pathlib.Path) -> None:
    """Delete a run directory that holds only Hydra's bookkeeping, and the parents this left empty
    (up to ``output_root``), so a failed start leaves nothing behind."""
    bookkeeping = {".hydra", "train.log", ATTEMPT_FILE, LOCK_FILE}
    if not run_dir.is_dir() or not {p.name for p in run_dir.iterdir()} <= bookkeeping:
        return
    shutil.rmtree(run_dir, ignore_errors=True)
    root = output_root.resolve()
    for parent in run_dir.resolve().parents:
        if parent == root or root not in parent.parents:
            break
        try:
            parent.rmdir()  # only succeeds while empty
        except OSError:
            break


@hydra.main(version_base="1.3", config_path="../conf", config_name="train")
def main(cfg: DictConfig) -> float | None:
    log_lightning_through_hydra()
    try:
        results, _ = train(cfg)
    except (ConfigError, NonFiniteLossError) as err:
        remove_if_no_result(pathlib.Path(cfg.output_dir), pathlib.Path(cfg.paths.output_dir))
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    if results["status"] != "ok":
        return None
    return results["best_val_mse"]


def log_lightning_through_hydra() -> None:
    """Send Lightning's log records to the handlers Hydra configured (console and the run's ``train.log``).

    Lightning gives its loggers handlers of their own (and stops propagation) when it is imported
    before logging is configured, which ``python -m pgnn.train`` always does: its lines were
    printed twice and missing from ``train.log``.
    """
    for name in ("lightning", "lightning.pytorch", "lightning.fabric"):
        lightning_log = logging.getLogger(name)
        lightning_log.handlers.clear()
        lightning_log.propagate = True


if __name__ == "__main__":
    main()
