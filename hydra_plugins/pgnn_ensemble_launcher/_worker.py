"""What one process does for a group: each job's bookkeeping as ``run_job`` does it, around one ``train_group``."""

import copy
import importlib
import logging
import os
import pathlib
import pickle
import sys
from collections.abc import Callable
from typing import Any

from hydra.core.hydra_config import HydraConfig
from hydra.core.utils import JobReturn, JobStatus
from omegaconf import DictConfig, ListConfig, OmegaConf, open_dict, read_write

from ._hydra_compat import (
    configure_logging,
    job_callbacks,
    job_environment,
    save_job_configs,
    start_worker,
)

# The launcher's logger: the lines a group logs keep the name they have in train.log and on the console.
log = logging.getLogger("hydra_plugins.pgnn_ensemble_launcher.ensemble_launcher")


# The task function whose jobs the launcher stacks: ``pgnn.train.main`` (``python -m pgnn.train``).
PGNN_TASK = ("pgnn.train", "main")


def task_function_name(function: Callable) -> tuple[str, str] | None:
    """``(module, qualified name)`` that ``function`` is imported by; None for a callable without one (an object).

    Under ``python -m pgnn.train`` the function's module is ``__main__``: its real name is ``pgnn.train``.
    """
    module, qualname = getattr(function, "__module__", None), getattr(function, "__qualname__", None)
    if not isinstance(module, str) or not isinstance(qualname, str):
        return None
    if module == "__main__" and getattr(sys.modules["__main__"], "__spec__", None) is not None:
        module = sys.modules["__main__"].__spec__.name  # python -m pgnn.train: pgnn.train
    return module, qualname


class TaskFunctionByName:
    """The task function Hydra gave the launcher, carried to the worker by its qualified name.

    Pickle cannot take it as it is: ``@hydra.main`` gave its module the decorated function under the
    same name, and under ``python -m`` that module is ``__main__``. The worker imports the module by
    its real name and unwraps the decorator, so ``hydra.callbacks`` see the function ``run_job`` shows.
    """

    def __init__(self, function: Callable) -> None:
        name = task_function_name(function)
        assert name is not None, "only pgnn.train's task function is run in a worker"
        self.module, self.qualname = name

    def resolve(self) -> Callable:
        """The task function itself, in this process."""
        found: Any = importlib.import_module(self.module)
        for part in self.qualname.split("."):
            found = getattr(found, part)
        return getattr(found, "__wrapped__", found)  # what @hydra.main wrapped


class GroupRun:
    """Train one group in this process (a local worker or a submitit job); returns each job's JobReturn.

    A class, so that submitit can requeue a preempted or timed-out group (``checkpoint``): its
    members then skip what finished and resume from their checkpoints, as ``train`` does.
    """

    def __init__(self, task_function: TaskFunctionByName) -> None:
        self.task_function = task_function

    def __call__(self, number: int, configs: list[DictConfig]) -> list[JobReturn]:
        return run_group(number, configs, self.task_function.resolve())

    def checkpoint(self, number: int, configs: list[DictConfig]) -> Any:
        import submitit

        return submitit.helpers.DelayedSubmission(self, number, configs)


def worker_started() -> None:
    """The local pool's initializer: importing pgnn makes the worker exit if the launcher dies (pgnn/lifetime.py)."""
    import pgnn  # noqa: F401


def run_group(number: int, configs: list[DictConfig], task_function: Callable) -> list[JobReturn]:
    """What ``run_job`` does for one job, done for every job of the group, around one ``train_group``."""
    from pgnn.errors import ConfigError, NonFiniteLossError
    from pgnn.training import log_lightning_through_hydra, on_job_failed

    start_worker(str(configs[0].hydra.job.name))
    hydra_config = HydraConfig.instance()
    templates, train_cfgs = [], []
    for config in configs:
        hydra_config.set_config(config)
        ret = job_return(config)
        pathlib.Path(config.hydra.runtime.output_dir).mkdir(parents=True, exist_ok=True)
        save_job_configs(ret, config)
        templates.append(ret)
        train_cfgs.append(standalone_config(ret.cfg))
    _configure_group_logging(configs)
    log_lightning_through_hydra()
    log.info(
        f"group {number}: training {len(configs)} jobs together: "
        + ", ".join(str(config.hydra.runtime.output_dir) for config in configs)
    )

    callbacks = job_callbacks(configs[0])
    with job_environment(configs[0]):
        for config in configs:
            hydra_config.set_config(config)
            callbacks.on_job_start(config=config, task_function=task_function)
        hydra_config.set_config(configs[0])  # train reads none of it: each config is resolvable alone
        outcomes = _train(train_cfgs)

    returns = []
    for template, cfg, outcome in zip(templates, train_cfgs, outcomes, strict=True):
        ret = with_outcome(template, outcome)
        if isinstance(outcome, ConfigError | NonFiniteLossError):  # as pgnn.train.main does
            on_job_failed(cfg)
        returns.append(ret)
    for handler in logging.getLogger().handlers:
        handler.flush()
    for config, ret in zip(configs, returns, strict=True):
        hydra_config.set_config(config)
        callbacks.on_job_end(config=config, job_return=ret)
    return returns


def _train(cfgs: list[DictConfig]) -> list[dict[str, Any] | Exception]:
    """``train_group`` on the group; if it raises, on each member alone, to tell which job fails.

    An exception in a member's place of what ``train_group`` returns is that job's failure.
    """
    from pgnn.training import train_group

    try:
        outcomes = train_group(cfgs)
    except Exception as err:
        if len(cfgs) == 1:
            outcomes = [err]
        else:
            log.warning(
                f"training the group's {len(cfgs)} jobs together failed ({type(err).__name__}: {err}); "
                "training them one by one to tell which job fails (finished ones are skipped)"
            )
            outcomes = [_train_alone(train_group, cfg) for cfg in cfgs]
    for cfg, outcome in zip(cfgs, outcomes, strict=True):
        if isinstance(outcome, Exception):
            _log_failure(cfg, outcome)
    return outcomes


def _train_alone(train_group: Callable, cfg: DictConfig) -> dict[str, Any] | Exception:
    try:
        return train_group([cfg])[0]
    except Exception as err:
        return err


def _log_failure(cfg: DictConfig, err: Exception) -> None:
    from pgnn.errors import ConfigError, NonFiniteLossError

    user_error = isinstance(err, ConfigError | NonFiniteLossError)  # their message says it all
    log.error(f"job {cfg.output_dir} failed: {type(err).__name__}: {err}", exc_info=None if user_error else err)


def job_return(config: DictConfig) -> JobReturn:
    """A JobReturn filled as ``run_job`` fills it before the task runs (HydraConfig set to ``config``)."""
    task_cfg = copy.deepcopy(config)
    with read_write(task_cfg), open_dict(task_cfg):
        del task_cfg["hydra"]
    hydra_cfg = copy.deepcopy(HydraConfig.instance().cfg)
    return JobReturn(
        overrides=list(OmegaConf.to_container(config.hydra.overrides.task)),
        cfg=task_cfg,
        hydra_cfg=hydra_cfg,
        working_dir=os.getcwd(),  # not changed: jobs with hydra.job.chdir=true are not stacked
        task_name=str(config.hydra.job.name),
    )


def with_outcome(template: JobReturn, outcome: dict[str, Any] | BaseException) -> JobReturn:
    """The JobReturn of a job whose ``train`` returned ``outcome`` (results) or raised it."""
    ret = copy.copy(template)
    if isinstance(outcome, BaseException):
        ret.status, ret.return_value = JobStatus.FAILED, _picklable(outcome)
    elif outcome.get("status") == "ok":  # what pgnn.train.main returns
        ret.status, ret.return_value = JobStatus.COMPLETED, outcome.get("best_val_mse")
    elif outcome.get("status") == "busy":  # another process trains it: skipped, as main does
        ret.status, ret.return_value = JobStatus.COMPLETED, None
    else:
        error = RuntimeError(f"train_members returned status {outcome.get('status')!r} for this job")
        ret.status, ret.return_value = JobStatus.FAILED, error
    return ret


def _picklable(err: BaseException) -> BaseException:
    """``err``, or a RuntimeError naming it where it cannot travel back from the worker process."""
    try:
        pickle.loads(pickle.dumps(err))
    except Exception:
        return RuntimeError(f"{type(err).__name__}: {err}")
    return err


def standalone_config(task_cfg: DictConfig) -> DictConfig:
    """A copy of a job's config whose ``${hydra:...}`` values (output_dir) are resolved for this job.

    ``HydraConfig`` is one per process, and one process trains the whole group. Values that only
    interpolate other keys (``${output_dir}/checkpoints``) stay interpolations, as
    ``member_group_key`` expects.
    """
    pinned = copy.deepcopy(task_cfg)
    for path in _hydra_interpolations(OmegaConf.to_container(pinned, resolve=False)):
        parent = pinned
        for part in path[:-1]:
            parent = parent[part]
        value = parent[path[-1]]  # resolved with the HydraConfig of this job (set by the caller)
        parent[path[-1]] = copy.deepcopy(value) if isinstance(value, DictConfig | ListConfig) else value
    return pinned


def _hydra_interpolations(node: Any, path: tuple = ()) -> list[tuple]:
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    found = []
    for key, value in items:
        if isinstance(value, dict | list):
            found += _hydra_interpolations(value, (*path, key))
        elif isinstance(value, str) and "${hydra:" in value.replace(" ", ""):
            found.append((*path, key))
    return found


def _configure_group_logging(configs: list[DictConfig]) -> None:
    """The first job's ``hydra.job_logging``, plus each other job's own handlers (its ``train.log``)."""
    first = configs[0].hydra.job_logging
    if first is None or OmegaConf.select(first, "root") is None:
        configure_logging(first, configs[0].hydra.verbose)
        return
    merged = OmegaConf.to_container(first, resolve=True)
    for n, config in enumerate(configs[1:], start=1):
        own = OmegaConf.to_container(config.hydra.job_logging, resolve=True) or {}
        for name, handler in (own.get("handlers") or {}).items():
            if handler == merged["handlers"].get(name):
                continue  # shared, e.g. the console
            merged["handlers"][f"{name}_job{n}"] = handler
            for logger in (merged["root"], *(merged.get("loggers") or {}).values()):
                if name in (logger.get("handlers") or []):
                    logger["handlers"].append(f"{name}_job{n}")
    configure_logging(OmegaConf.create(merged), configs[0].hydra.verbose)
