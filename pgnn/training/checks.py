"""The configuration checks: each setting a user can get wrong is validated here, once.

``check_config`` runs before any data is generated or any directory is made (the ensemble
launcher runs it while it plans a sweep, ``pgnn.training.plan_job``); the data settings are
checked by the data module (``build_datamodule``), the net's size against the data once it is
loaded, and the precision once Lightning has parsed it.
"""

from __future__ import annotations

import functools
from typing import Any

import hydra
import lightning.pytorch as L
import torch
from hydra.errors import InstantiationException
from omegaconf import DictConfig, OmegaConf

from pgnn.data.datamodule import ContactDataModule
from pgnn.errors import ConfigError
from pgnn.modules import losses
from pgnn.modules.baselines import BASELINES
from pgnn.modules.member_settings import ADAM_FIXED, PROJECTIONS, AdamSettings

_MONITORED = ("val/mse", "val/l_imp", "val/violation_rate")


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
        if projection.get("metric") not in PROJECTIONS[1:]:
            raise ConfigError(f"model.projection.metric = {projection.get('metric')!r} is invalid: mass or euclidean")
        _int_at_least(cfg, "model.projection.warm_start_epochs", 0)
    baseline = OmegaConf.select(cfg, "model.baseline")
    if baseline is not None and baseline not in BASELINES:
        raise ConfigError(f"model.baseline = {baseline!r} is invalid: allowed {list(BASELINES)} or null")
    if not isinstance(OmegaConf.select(cfg, "trainer.compile", default=True), bool):
        raise ConfigError(f"trainer.compile = {cfg.trainer.compile!r} is invalid: true or false")
    _check_callbacks(cfg)


def _check_callbacks(cfg: DictConfig) -> None:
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


def build_schedule(cfg: DictConfig) -> Any:
    """Instantiate the λ schedule; its constructor validates the parameters (ConfigError, unwrapped)."""
    try:
        return hydra.utils.instantiate(schedule_params(cfg))
    except InstantiationException as err:
        if isinstance(err.__cause__, ConfigError):
            raise err.__cause__ from None
        raise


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


def check_net_fits_data(cfg: DictConfig, datamodule: ContactDataModule) -> None:
    """``model.net``'s input and output sizes against the loaded data's (after ``datamodule.setup``)."""
    in_dim = datamodule.parts["train"]["x"].shape[1]
    out_dim = datamodule.parts["train"]["y"].shape[1]
    if (cfg.model.net.in_dim, cfg.model.net.out_dim) != (in_dim, out_dim):
        raise ConfigError(
            f"model.net.in_dim/out_dim = {cfg.model.net.in_dim}/{cfg.model.net.out_dim} is invalid: "
            f"the data has {in_dim} inputs and {out_dim} targets"
        )


def check_precision(trainer: L.Trainer) -> None:
    """The trainer's precision: the member step computes in 32 or 64 bit floats only."""
    if str(trainer.precision) not in ("32-true", "64-true"):
        raise ConfigError(f"trainer.precision = {trainer.precision} is invalid: allowed 32-true, 64-true")
