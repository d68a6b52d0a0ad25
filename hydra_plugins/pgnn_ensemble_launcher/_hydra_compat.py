"""Every use of Hydra's internals by the ensemble launcher (checked against hydra-core 1.3.x: 1.3.8).

The plugin API (``Launcher``, ``HydraContext``, ``JobReturn``) does not cover what the launcher repeats of
``BasicLauncher.launch`` and ``hydra.core.utils.run_job``: one process runs several jobs, so it does for
each what those do for one. Each function names the Hydra code it mirrors; on a Hydra upgrade compare
them with ``hydra/_internal/core_plugins/basic_launcher.py`` and ``hydra/core/utils.py``. Jobs the
launcher does not stack are run by ``run_job`` itself (``run_job_here``), as ``BasicLauncher`` runs them.
"""

import contextlib
import importlib
import io
import os
import pathlib
import pickle
import sys
from collections.abc import Iterator, Sequence
from typing import Any

from hydra import version
from hydra._internal.callbacks import Callbacks
from hydra.core.hydra_config import HydraConfig
from hydra.core.singleton import Singleton
from hydra.core.utils import (
    JobReturn,
    JobRuntime,
    _save_config,
    configure_log,
    env_override,
    filter_overrides,
    run_job,
    setup_globals,
)
from hydra.types import HydraContext, TaskFunction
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


def job_changes_dir(config: DictConfig) -> bool:
    """Whether ``run_job`` would change into the job's directory: ``hydra.job.chdir``, or when it is null
    the default of the app's ``version_base`` (``True`` before 1.2), as ``run_job`` decides it."""
    chdir = OmegaConf.select(config, "hydra.job.chdir")
    if chdir is None:
        return not version.base_at_least("1.2")
    return bool(chdir)


def run_job_here(
    hydra_context: HydraContext, task_function: TaskFunction, launch_config: DictConfig, job_config: DictConfig
) -> JobReturn:
    """One job run in this process exactly as ``BasicLauncher.launch`` runs it: ``run_job`` (output dir,
    ``.hydra`` files, chdir, job logging, callbacks, the task), then Hydra's own logging set up again."""
    ret = run_job(
        hydra_context=hydra_context,
        task_function=task_function,
        config=job_config,
        job_dir_key="hydra.sweep.dir",
        job_subdir_key="hydra.sweep.subdir",
    )
    configure_log(launch_config.hydra.hydra_logging, launch_config.hydra.verbose)
    return ret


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
    return shown(config.hydra.overrides.task)


def shown(overrides: Sequence[str]) -> list[str]:
    """Overrides as ``BasicLauncher.launch`` logs them before it composes the job (no hydra.* ones)."""
    return list(filter_overrides(list(overrides)))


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


def for_another_process(*objects: Any) -> bytes:
    """``objects`` with Hydra's singletons (the ConfigStore, JobRuntime, HydraConfig, ...), pickled for another
    process, as Hydra's joblib launcher hands the singletons to its workers (``Singleton.get_state``), but with
    the standard pickle:

    - without the resolvers: registered resolvers are closures, which only joblib's cloudpickle sends; a
      process sets up its own (``in_this_process``);
    - a plugin's class by its importable name: Hydra's plugin scan runs plugin modules again outside
      ``sys.modules``, so the classes its configs hold (a launcher's config) are not the importable ones.
    """
    return pickled((Singleton.get_state()["instances"], objects))


def pickled(obj: Any) -> bytes:
    """``pickle.dumps(obj)`` with a plugin's classes by their importable names (``for_another_process``): what a
    process that scanned Hydra's plugins sends another (``pickle.loads`` reads it)."""
    buffer = io.BytesIO()
    _ByImportableName(buffer).dump(obj)
    return buffer.getvalue()


def in_this_process(pickled: bytes) -> tuple:
    """The objects of ``for_another_process``, with its singletons set (``Singleton.set_state``) and Hydra's
    resolvers set up here (``setup_globals``)."""
    from omegaconf.basecontainer import BaseContainer

    instances, objects = pickle.loads(pickled)
    Singleton.set_state({"instances": instances, "omegaconf_resolvers": dict(BaseContainer._resolvers)})
    setup_globals()
    return objects


class _ByImportableName(pickle.Pickler):
    def reducer_override(self, obj):
        """A class that is not the one its module's name imports (the plugin scan's copy): by its name."""
        if isinstance(obj, type):
            module = sys.modules.get(obj.__module__)
            if module is None or _attribute(module, obj.__qualname__) is not obj:
                return _importable, (obj.__module__, obj.__qualname__)
        return NotImplemented


def _importable(module: str, qualname: str) -> type:
    return _attribute(importlib.import_module(module), qualname)


def _attribute(module: Any, qualname: str) -> Any:
    """``module.<qualname>`` for a dotted ``qualname`` (a nested class), or None."""
    obj = module
    for name in qualname.split("."):
        obj = getattr(obj, name, None)
    return obj
