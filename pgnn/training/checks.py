"""The configuration checks: each setting a user can get wrong is validated here, once.

``check_config`` runs before any data is generated or any directory is made (the ensemble
launcher runs it while it plans a sweep, ``pgnn.training.plan_job``); the data settings are
checked by the data module (``build_datamodule``), the net's size against the data once it is
loaded, and the precision once Lightning has parsed it.
"""

from __future__ import annotations

import functools
import itertools
import math
import re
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
from pgnn.modules.structure import NET_OUTPUTS, STRUCTURES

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
    _check_prior(cfg)
    adam_settings(cfg)  # model.optimizer: what torch.optim.Adam refuses


def _check_prior(cfg: DictConfig) -> None:
    """``model.structure`` and ``model.prior`` (error in [0, 1), an integer seed, a wall's frequency or null)."""
    structure = OmegaConf.select(cfg, "model.structure")
    if structure is not None and structure not in STRUCTURES:
        raise ConfigError(f"model.structure = {structure!r} is invalid: allowed {list(STRUCTURES)} or null")
    if structure is not None and OmegaConf.select(cfg, "model.prior") is None:
        raise ConfigError(
            f"model.structure = {structure} needs model.prior (error, seed): see conf/model/residual.yaml"
        )
    if OmegaConf.select(cfg, "model.prior") is None:
        return
    error = OmegaConf.select(cfg, "model.prior.error")
    if isinstance(error, bool) or not isinstance(error, (int, float)) or not 0 <= error < 1:
        raise ConfigError(f"model.prior.error = {error!r} is invalid: a relative error in [0, 1)")
    _int_at_least(cfg, "model.prior.seed", 0)
    wall_hz = OmegaConf.select(cfg, "model.prior.wall_hz")
    if wall_hz is None:
        return
    if isinstance(wall_hz, bool) or not isinstance(wall_hz, (int, float)) or not 0 < wall_hz < math.inf:
        raise ConfigError(f"model.prior.wall_hz = {wall_hz!r} is invalid: a frequency > 0 in Hz, or null (no wall)")
    if structure is None:
        raise ConfigError(
            "model.prior.wall_hz is set, but the wall (pgnn/modules/wall.py) belongs to a model on the prior "
            "(model.structure: residual or contact_force); see conf/model/residual_wall.yaml"
        )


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
    """Instantiate the λ schedule; its constructor validates the parameters.

    Raises:
        ConfigError: the constructor's, naming the key the user set: ``lambda_imp`` where the parameter is
            ``${lambda_imp}`` (``conf/lambda_schedule/*.yaml``), ``lambda_schedule.<parameter>`` where it was set.
    """
    try:
        return hydra.utils.instantiate(schedule_params(cfg))
    except InstantiationException as err:
        if isinstance(err.__cause__, ConfigError):  # lambda_rules names lambda_schedule.<parameter>
            message = re.sub(r"\blambda_schedule\.\w+", lambda key: key_set(cfg, key.group(0)), str(err.__cause__))
            raise ConfigError(message) from None
        raise ConfigError(f"lambda_schedule cannot be built: {' '.join(str(err).split())}") from None


_PLAIN_INTERPOLATION = re.compile(r"\$\{([A-Za-z_][\w.]*)\}")


def key_set(cfg: DictConfig, key: str) -> str:
    """The key the user set to give ``key`` its value: ``key``, or the key it interpolates, followed.

    ``lambda_schedule.value`` is ``${lambda_imp}`` in ``conf/lambda_schedule/constant.yaml``: a user who
    typed ``lambda_imp=-5`` set ``lambda_imp``; one who typed ``lambda_schedule.value=-5`` replaced the
    interpolation, so that key is the one set. Only plain ``${a.b}`` references are followed.
    """
    for _ in range(16):  # a chain of references (OmegaConf itself refuses a cycle)
        parent, _, leaf = key.rpartition(".")
        node = OmegaConf.select(cfg, parent) if parent else cfg
        raw = OmegaConf.to_container(node, resolve=False).get(leaf) if isinstance(node, DictConfig) else None
        match = _PLAIN_INTERPOLATION.fullmatch(raw) if isinstance(raw, str) else None
        if match is None:
            return key
        key = match.group(1)
    return key


# The Adam options the member step reads (lr, betas, eps) or that only choose how torch would run it.
_ADAM_OPTIONS = ("lr", "betas", "eps", "foreach", "capturable", "fused")


def adam_settings(cfg: DictConfig) -> AdamSettings:
    """``model.optimizer`` as the member step's Adam settings.

    The member step implements Adam itself, so ``torch.optim.Adam``'s argument checks are run here on
    the options as given: what torch refuses (lr < 0, eps < 0, betas outside [0, 1), ...) is refused.

    Raises:
        ConfigError: another optimiser, a value torch.optim.Adam refuses (naming the key set), or an Adam
            option the member step does not implement.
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
    unknown = set(options) - set(_ADAM_OPTIONS) - set(ADAM_FIXED)
    if unknown:
        raise ConfigError(f"model.optimizer: {sorted(unknown)} are not supported (lr, betas, eps are)")
    _refuse_what_torch_refuses(cfg, options)
    for key, default in ADAM_FIXED.items():
        if options.pop(key, default) != default:
            raise ConfigError(f"model.optimizer.{key} = {cfg.model.optimizer[key]!r} is invalid: only {default!r}")
    betas = tuple(float(b) for b in options.get("betas", (0.9, 0.999)))
    return AdamSettings(lr=float(options.get("lr", 1e-3)), betas=betas, eps=float(options.get("eps", 1e-8)))


def _torch_refusal(options: dict[str, Any]) -> str | None:
    """What ``torch.optim.Adam(params, **options)`` raises (its argument checks), or None where it accepts them."""
    try:
        torch.optim.Adam([torch.zeros(1, requires_grad=True)], **options)
    except Exception as err:  # ValueError for a bad value; RuntimeError, TypeError, IndexError for some others
        return str(err)
    return None


def _refuse_what_torch_refuses(cfg: DictConfig, options: dict[str, Any]) -> None:
    """One ConfigError naming the option torch.optim.Adam refuses (or the two it refuses together)."""
    refusal = _torch_refusal(options)
    if refusal is None:
        return
    for size in (1, 2):  # one value torch refuses alone (lr < 0), or a pair (a Tensor lr with foreach=True)
        for keys in itertools.combinations(options, size):
            reason = _torch_refusal({key: options[key] for key in keys})
            if reason is not None:
                named = " with ".join(
                    f"{key_set(cfg, f'model.optimizer.{k}')} = {cfg.model.optimizer[k]}" for k in keys
                )
                verb = (
                    "is invalid: torch.optim.Adam refuses it"
                    if size == 1
                    else "are invalid: torch.optim.Adam refuses the two"
                )
                raise ConfigError(f"{named} {verb} ({reason})")
    raise ConfigError(f"model.optimizer = {options} is invalid: torch.optim.Adam refuses it ({refusal})")


def check_net_fits_data(cfg: DictConfig, datamodule: ContactDataModule) -> None:
    """``model.net``'s input and output sizes against the loaded data's (after ``datamodule.setup``)."""
    in_dim = datamodule.parts["train"]["x"].shape[1]
    out_dim = datamodule.parts["train"]["y"].shape[1]
    structure = OmegaConf.select(cfg, "model.structure")
    out_dim = NET_OUTPUTS.get(structure) or out_dim  # a contact-force network outputs the force, not q̈
    if (cfg.model.net.in_dim, cfg.model.net.out_dim) != (in_dim, out_dim):
        raise ConfigError(
            f"model.net.in_dim/out_dim = {cfg.model.net.in_dim}/{cfg.model.net.out_dim} is invalid: "
            f"the data has {in_dim} inputs and {out_dim} targets"
        )


def check_precision(trainer: L.Trainer) -> None:
    """The trainer's precision: the member step computes in 32 or 64 bit floats only."""
    if str(trainer.precision) not in ("32-true", "64-true"):
        raise ConfigError(f"trainer.precision = {trainer.precision} is invalid: allowed 32-true, 64-true")
