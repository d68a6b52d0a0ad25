"""Every use of Hydra's internals by the ensemble launcher (checked against hydra-core 1.3.x: 1.3.8).

The plugin API (``Launcher``, ``HydraContext``, ``JobReturn``) does not cover what the launcher repeats of
``BasicLauncher.launch`` and ``hydra.core.utils.run_job``: one process runs several jobs, so it does for
each what those do for one. Each function names the Hydra code it mirrors; on a Hydra upgrade compare
them with ``hydra/_internal/core_plugins/basic_launcher.py`` and ``hydra/core/utils.py``.
"""

import contextlib
import os
import pathlib
from collections.abc import Iterator, Sequence
from typing import Any

from hydra._internal.callbacks import Callbacks
from hydra.core.hydra_config import HydraConfig
from hydra.core.utils import (
    JobReturn,
    JobRuntime,
    _save_config,
    configure_log,
    env_override,
    filter_overrides,
    setup_globals,
)
from hydra.types import HydraContext
from omegaconf import DictConfig, OmegaConf, open_dict, read_write


def start_launch(config: DictConfig) -> None:
    """The resolvers and Hydra's own logging, as ``BasicLauncher.launch`` sets them up first."""
    setup_globals()
    configure_log(config.hydra.hydra_logging, config.hydra.verbose)


def compose_job(hydra_context: HydraContext, config: DictConfig, overrides: Sequence[str], num: int) -> DictConfig:
    """A job's full config, as ``BasicLauncher.launch`` composes it (``load_sweep_config``, job id and num)."""
    job_config = hydra_context.config_loader.load_sweep_config(config, list(overrides))
    with open_dict(job_config):
        job_config.hydra.job.id = num
        job_config.hydra.job.num = num
    return job_config


@contextlib.contextmanager
def job_hydra_config(config: DictConfig) -> Iterator[None]:
    """``HydraConfig`` set to a job's config with its output dir, as ``run_job`` sets it; restored after."""
    hydra_config = HydraConfig.instance()
    previous = hydra_config.cfg
    try:
        hydra_config.set_config(config)
        output_dir = os.path.join(str(config.hydra.sweep.dir), str(config.hydra.sweep.subdir))
        with read_write(config.hydra.runtime), open_dict(config.hydra.runtime):
            config.hydra.runtime.output_dir = os.path.abspath(output_dir)
        hydra_config.set_config(config)
        yield
    finally:
        hydra_config.cfg = previous


def shown_overrides(config: DictConfig) -> list[str]:
    """A job's overrides as ``BasicLauncher.launch`` logs them (``filter_overrides``: no hydra.* ones)."""
    return list(filter_overrides(config.hydra.overrides.task))


def start_worker(job_name: str) -> None:
    """A fresh process made ready for jobs: the resolvers, and the job name ``run_hydra`` records."""
    setup_globals()
    JobRuntime.instance().set("name", job_name)


def save_job_configs(ret: JobReturn, config: DictConfig) -> None:
    """``.hydra/{config,hydra,overrides}.yaml`` of a job, written as ``run_job`` writes them."""
    if config.hydra.output_subdir is None:
        return
    hydra_output = pathlib.Path(config.hydra.runtime.output_dir) / str(config.hydra.output_subdir)
    _save_config(ret.cfg, "config.yaml", hydra_output)
    _save_config(ret.hydra_cfg, "hydra.yaml", hydra_output)
    _save_config(config.hydra.overrides.task, "overrides.yaml", hydra_output)


def configure_logging(job_logging: Any, verbose: Any) -> None:
    """Python logging configured from a ``hydra.job_logging``-shaped config, as ``run_job`` does."""
    configure_log(job_logging, verbose)


def job_callbacks(config: DictConfig) -> Callbacks:
    """The ``hydra.callbacks`` that ``run_job`` calls around a job (``on_job_start``, ``on_job_end``)."""
    return Callbacks(config)


def job_environment(config: DictConfig) -> contextlib.AbstractContextManager:
    """``hydra.job.env_set`` in ``os.environ``, as ``run_job`` sets it around the task."""
    return env_override(OmegaConf.to_container(config.hydra.job.env_set, resolve=True))


def job_error(ret: JobReturn) -> BaseException:
    """The exception of a FAILED ``JobReturn``, read without raising it (``return_value`` raises)."""
    return ret._return_value
