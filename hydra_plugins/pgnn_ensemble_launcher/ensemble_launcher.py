"""``hydra/launcher=ensemble``: a sweep's jobs trained in groups of compatible members.

    python -m pgnn.train -m experiment=table1 hydra/launcher=ensemble [hydra.launcher.n_jobs=4]

The launcher composes every job's config as Hydra's basic launcher does, puts the jobs whose
``pgnn.train.member_group_key`` agree (and whose ``hydra.job.env_set`` and ``hydra.callbacks``
agree: they apply to a whole process) into one group of at most ``max_members``, and trains each
group with ``pgnn.train.train_members`` in one process: up to ``n_jobs`` local processes at once
(``executor: local``), or one submitit job per group (``executor: submitit``). Groups start
heaviest first (the most training samples per epoch), so the processes end close together.

A job keeps what the basic launcher gives it: its directory, ``.hydra/{config,hydra,overrides}.yaml``
(written as ``hydra.core.utils.run_job`` writes them, by the process that trains the group, when the
group starts), ``train.log`` and what ``train`` writes there (TensorBoard, checkpoints,
results.json). One process trains all members of a group, so its log lines go to the console and
to every member's ``train.log`` (a line about one job names that job's directory).
``<sweep dir>/ensemble_groups.json`` lists every launch's groups with their members' directories
and, once they are done, each job's status.

A job that already finished with the same config is not started again (its files are left as they
are). A job whose settings ``pgnn.train.check_config`` or its λ schedule reject fails before a
directory is made (as ``pgnn.train.main`` leaves none). A job that fails while its group trains
fails alone: the group's members are then trained one by one, so the finished ones are skipped and
the others resume or start. Each failed job is a FAILED ``JobReturn`` (the other jobs and groups go
on), and Hydra reports the first one once every group is done.

Only ``python -m pgnn.train`` is launched this way (the launcher calls ``pgnn.train.train_members``,
not the task function); ``hydra.job.chdir=true`` is refused, as one process holds several jobs.
"""

# No ``from __future__ import annotations``: Hydra's plugin scan runs this module without entering
# it in sys.modules, where dataclasses look up string annotations.
import copy
import datetime
import json
import logging
import multiprocessing
import os
import pathlib
import pickle
import sys
from collections.abc import Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from hydra.core.utils import (
    JobReturn,
    JobRuntime,
    JobStatus,
    _save_config,
    configure_log,
    env_override,
    filter_overrides,
    setup_globals,
)
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, ListConfig, OmegaConf, open_dict, read_write

# pgnn itself (torch, Lightning) is imported where it is used: Hydra imports this module whenever it
# looks for plugins, also in processes that never launch a sweep.

log = logging.getLogger(__name__)

MANIFEST_FILE = "ensemble_groups.json"  # in the sweep directory
EXECUTORS = ("local", "submitit")


@dataclass
class EnsembleLauncherConf:
    _target_: str = "hydra_plugins.pgnn_ensemble_launcher.ensemble_launcher.EnsembleLauncher"

    # Groups trained at once: local processes (executor=local) or SLURM array tasks running at once
    # (executor=submitit, cluster=slurm). null: one per CPU core this process may use.
    n_jobs: int | None = None
    # A group with more members is split into as few groups as this allows, of near-equal size.
    max_members: int = 128
    # Where a group runs: local (a process of this machine) | submitit (one submitit job per group).
    executor: str = "local"

    # executor=submitit only:
    # slurm | local (submitit's LocalExecutor: this machine, for trying it out) | null (slurm if found)
    cluster: str | None = None
    submitit_folder: str = "${hydra.sweep.dir}/.submitit/%j"  # submitit's pickles and each group's stdout/stderr
    timeout_min: int = 180  # per group: it trains all its members (they resume if it is requeued)
    cpus_per_task: int = 1
    mem_gb: int = 4
    gpus_per_node: int = 0
    partition: str | None = None  # SLURM partition (most clusters require one)
    additional_parameters: dict[str, Any] = field(default_factory=dict)  # any sbatch option, e.g. {account: x}


ConfigStore.instance().store(
    group="hydra/launcher", name="ensemble", node=EnsembleLauncherConf, provider="pgnn_ensemble_launcher"
)


@dataclass
class _Job:
    """One job of the sweep, composed as Hydra composes it, and what the launcher decided for it."""

    num: int
    config: DictConfig  # the full config; hydra.runtime.output_dir set as run_job sets it
    template: JobReturn  # cfg, hydra_cfg, overrides ... as run_job fills them, without a status
    group_key: tuple[str, str]  # (member_group_key, the process-wide hydra settings)
    finished: dict | None  # results of an earlier run of this config in its directory
    error: Exception | None  # rejected by check_config


@dataclass
class _Group:
    number: int
    jobs: list[_Job]


class EnsembleLauncher(Launcher):
    def __init__(
        self,
        *,
        n_jobs: int | None = None,
        max_members: int = 128,
        executor: str = "local",
        cluster: str | None = None,
        submitit_folder: str = ".submitit/%j",
        timeout_min: int = 180,
        cpus_per_task: int = 1,
        mem_gb: int = 4,
        gpus_per_node: int = 0,
        partition: str | None = None,
        additional_parameters: dict[str, Any] | None = None,
    ) -> None:
        self.n_jobs = n_jobs
        self.max_members = max_members
        self.executor = executor
        self.cluster = cluster
        self.submitit_folder = submitit_folder
        self.submitit_parameters: dict[str, Any] = {
            "timeout_min": timeout_min,
            "cpus_per_task": cpus_per_task,
            "mem_gb": mem_gb,
            "gpus_per_node": gpus_per_node,
        }
        if partition is not None:
            self.submitit_parameters["slurm_partition"] = partition
        if additional_parameters:
            extra = additional_parameters
            self.submitit_parameters["slurm_additional_parameters"] = (
                OmegaConf.to_container(extra, resolve=True) if OmegaConf.is_config(extra) else dict(extra)
            )
        self.config: DictConfig | None = None
        self.hydra_context: HydraContext | None = None
        self.task_function: TaskFunction | None = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.config = config
        self.hydra_context = hydra_context
        self.task_function = task_function
        self._check_settings()  # before the sweeper makes the sweep directory

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        setup_globals()
        assert self.config is not None and self.hydra_context is not None
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        sweep_dir = pathlib.Path(str(self.config.hydra.sweep.dir))
        sweep_dir.mkdir(parents=True, exist_ok=True)
        log.info(f"Ensemble launcher: {len(job_overrides)} jobs, sweep output dir: {sweep_dir}")

        jobs = [self._compose(initial_job_idx + i, overrides) for i, overrides in enumerate(job_overrides)]
        returns: dict[int, JobReturn] = {}
        to_train = []
        for job in jobs:
            line = " ".join(filter_overrides(job.config.hydra.overrides.task))
            if job.finished is not None:
                log.info(f"\t#{job.num} : {line} (finished before: not started again)")
                returns[job.num] = _with_outcome(job.template, job.finished)
            elif job.error is not None:
                log.error(f"\t#{job.num} : {line} (not started: {job.error})")
                returns[job.num] = _with_outcome(job.template, job.error)
            else:
                log.info(f"\t#{job.num} : {line}")
                to_train.append(job)
        groups = _heaviest_first(
            _make_groups(to_train, self.max_members), lambda group: _samples_per_epoch(group.jobs[0].config)
        )
        for group in groups:
            members = ", ".join(f"#{job.num}" for job in group.jobs)
            log.info(f"\tgroup {group.number} ({len(group.jobs)} members): {members}")
        manifest = _Manifest(sweep_dir, self._description(), jobs, groups)
        manifest.write(returns)

        if groups:
            outcomes = self._run_local(groups) if self.executor == "local" else self._run_submitit(groups)
            for group, outcome in zip(groups, outcomes, strict=True):
                if isinstance(outcome, BaseException):
                    log.error(f"group {group.number} did not finish: {type(outcome).__name__}: {outcome}")
                    outcome = [_with_outcome(job.template, outcome) for job in group.jobs]
                for job, ret in zip(group.jobs, outcome, strict=True):
                    returns[job.num] = ret
        manifest.write(returns)
        for job in jobs:
            ret = returns[job.num]
            if ret.status == JobStatus.FAILED and job.error is None:
                error = ret._return_value
                log.error(f"#{job.num} failed ({type(error).__name__}: {error}): {job.config.hydra.runtime.output_dir}")
        return [returns[job.num] for job in jobs]

    def _check_settings(self) -> None:
        """A bad launcher setting ends the sweep with one line naming it (exit status 2, as pgnn.train.main)."""
        error = None
        if self.executor not in EXECUTORS:
            error = f"hydra.launcher.executor = {self.executor!r} is invalid: allowed {list(EXECUTORS)}"
        for key, value in (("n_jobs", self.n_jobs), ("max_members", self.max_members)):
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
                error = f"hydra.launcher.{key} = {value!r} is invalid: must be an integer >= 1"
        if OmegaConf.select(self.config, "hydra.job.chdir"):
            error = "hydra.job.chdir = true is invalid with hydra/launcher=ensemble: one process trains several jobs"
        if error is not None:
            print(f"error: {error}", file=sys.stderr)
            sys.exit(2)

    def _processes(self, groups: int) -> int:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
        return max(1, min(self.n_jobs or cores, groups))

    def _description(self) -> dict[str, Any]:
        where = self.executor if self.executor == "local" else f"submitit ({self.cluster or 'auto'})"
        return {"executor": where, "n_jobs": self.n_jobs, "max_members": self.max_members}

    def _compose(self, num: int, overrides: Sequence[str]) -> _Job:
        """The job's config as BasicLauncher composes it, its output dir as run_job sets it, and its group."""
        import pgnn.train as pgnn_train
        from pgnn.errors import ConfigError

        assert self.hydra_context is not None and self.config is not None
        config = self.hydra_context.config_loader.load_sweep_config(self.config, list(overrides))
        with open_dict(config):
            config.hydra.job.id = num
            config.hydra.job.num = num
        hydra_config = HydraConfig.instance()
        previous = hydra_config.cfg
        try:
            hydra_config.set_config(config)
            output_dir = os.path.join(str(config.hydra.sweep.dir), str(config.hydra.sweep.subdir))
            with read_write(config.hydra.runtime), open_dict(config.hydra.runtime):
                config.hydra.runtime.output_dir = os.path.abspath(output_dir)
            hydra_config.set_config(config)
            template = _job_return(config)
            process_wide = {k: _plain(OmegaConf.select(config, f"hydra.{k}")) for k in ("job.env_set", "callbacks")}
            group_key = (pgnn_train.member_group_key(config), json.dumps(process_wide, sort_keys=True, default=str))
            config_hash = pgnn_train.run_config_hash(config)
            finished = pgnn_train.finished_results(pathlib.Path(config.hydra.runtime.output_dir), config_hash)
            error = None
            if finished is None:
                try:  # cheap, and it keeps one bad member from splitting its whole group
                    pgnn_train.check_config(config)
                    pgnn_train.build_schedule(config)
                except ConfigError as err:
                    error = err
        finally:
            hydra_config.cfg = previous
        return _Job(num, config, template, group_key, finished, error)

    def _run_local(self, groups: list[_Group]) -> list[list[JobReturn] | BaseException]:
        processes = self._processes(len(groups))
        log.info(f"training {len(groups)} groups in {processes} local processes")
        context = multiprocessing.get_context("spawn")
        pool = ProcessPoolExecutor(max_workers=processes, mp_context=context, initializer=_worker_started)
        try:
            futures = {pool.submit(GroupRun(), g.number, [j.config for j in g.jobs]): g for g in groups}
            for future in as_completed(futures):
                _log_group_done(futures[future], future)
            return [_result(future) for future in futures]
        finally:
            pool.shutdown(cancel_futures=True)  # interrupted: groups not started yet never start

    def _run_submitit(self, groups: list[_Group]) -> list[list[JobReturn] | BaseException]:
        import submitit  # only this executor needs it (pgnn[launchers])

        assert self.config is not None
        executor = submitit.AutoExecutor(folder=self.submitit_folder, cluster=self.cluster)
        parameters = {**self.submitit_parameters, "name": str(self.config.hydra.job.name)}
        if self.n_jobs is not None:
            parameters["slurm_array_parallelism"] = self.n_jobs
        executor.update_parameters(**parameters)
        submitted = executor.map_array(
            GroupRun(), [g.number for g in groups], [[j.config for j in g.jobs] for g in groups]
        )
        for group, job in zip(groups, submitted, strict=True):
            log.info(f"group {group.number}: submitit job {job.job_id} ({executor.cluster})")
        outcomes: list[list[JobReturn] | BaseException] = []
        for job in submitted:
            try:
                outcomes.append(job.result())
            except Exception as err:  # the job itself failed (killed, timed out): its members did not finish
                outcomes.append(err)
        return outcomes


class GroupRun:
    """Train one group in this process (a local worker or a submitit job); returns each job's JobReturn.

    A class, so that submitit can requeue a preempted or timed-out group (``checkpoint``): its
    members then skip what finished and resume from their checkpoints, as ``train`` does.
    """

    def __call__(self, number: int, configs: list[DictConfig]) -> list[JobReturn]:
        return _train_group(number, configs)

    def checkpoint(self, number: int, configs: list[DictConfig]) -> Any:
        import submitit

        return submitit.helpers.DelayedSubmission(self, number, configs)


def _train_group(number: int, configs: list[DictConfig]) -> list[JobReturn]:
    """What ``run_job`` does for one job, done for every job of the group, around one ``train_members``."""
    from hydra._internal.callbacks import Callbacks

    import pgnn.train as pgnn_train
    from pgnn.errors import ConfigError, NonFiniteLossError

    setup_globals()
    JobRuntime.instance().set("name", str(configs[0].hydra.job.name))
    hydra_config = HydraConfig.instance()
    templates, train_cfgs = [], []
    for config in configs:
        hydra_config.set_config(config)
        ret = _job_return(config)
        output_dir = pathlib.Path(config.hydra.runtime.output_dir)
        output_dir.mkdir(parents=True, exist_ok=True)
        if config.hydra.output_subdir is not None:
            hydra_output = output_dir / str(config.hydra.output_subdir)
            _save_config(ret.cfg, "config.yaml", hydra_output)
            _save_config(ret.hydra_cfg, "hydra.yaml", hydra_output)
            _save_config(config.hydra.overrides.task, "overrides.yaml", hydra_output)
        templates.append(ret)
        train_cfgs.append(_standalone(ret.cfg))
    _configure_group_logging(configs)
    pgnn_train.log_lightning_through_hydra()
    log.info(
        f"group {number}: training {len(configs)} jobs together: "
        + ", ".join(str(config.hydra.runtime.output_dir) for config in configs)
    )

    callbacks = Callbacks(configs[0])
    task_function = getattr(pgnn_train.main, "__wrapped__", pgnn_train.main)
    with env_override(OmegaConf.to_container(configs[0].hydra.job.env_set, resolve=True)):
        for config in configs:
            hydra_config.set_config(config)
            callbacks.on_job_start(config=config, task_function=task_function)
        hydra_config.set_config(configs[0])  # train reads none of it: each config is resolvable alone
        outcomes = _train(pgnn_train, train_cfgs)

    returns = []
    for template, cfg, outcome in zip(templates, train_cfgs, outcomes, strict=True):
        ret = _with_outcome(template, outcome)
        if isinstance(outcome, ConfigError | NonFiniteLossError):  # as pgnn.train.main does
            pgnn_train.remove_if_no_result(pathlib.Path(cfg.output_dir), pathlib.Path(cfg.paths.output_dir))
        returns.append(ret)
    for handler in logging.getLogger().handlers:
        handler.flush()
    for config, ret in zip(configs, returns, strict=True):
        hydra_config.set_config(config)
        callbacks.on_job_end(config=config, job_return=ret)
    return returns


def _train(pgnn_train, cfgs: list[DictConfig]) -> list[dict[str, Any] | Exception]:
    """``train_members`` on the group; if it raises, on each member alone, to tell which job fails.

    An exception in a member's place of what ``train_members`` returns is that job's failure.
    """
    try:
        outcomes = pgnn_train.train_members(cfgs)
    except Exception as err:
        if len(cfgs) == 1:
            outcomes = [err]
        else:
            log.warning(
                f"training the group's {len(cfgs)} jobs together failed ({type(err).__name__}: {err}); "
                "training them one by one to tell which job fails (finished ones are skipped)"
            )
            outcomes = [_train_alone(pgnn_train, cfg) for cfg in cfgs]
    for cfg, outcome in zip(cfgs, outcomes, strict=True):
        if isinstance(outcome, Exception):
            _log_failure(cfg, outcome)
    return outcomes


def _train_alone(pgnn_train, cfg: DictConfig) -> dict[str, Any] | Exception:
    try:
        return pgnn_train.train_members([cfg])[0]
    except Exception as err:
        return err


def _log_failure(cfg: DictConfig, err: Exception) -> None:
    from pgnn.errors import ConfigError, NonFiniteLossError

    user_error = isinstance(err, ConfigError | NonFiniteLossError)  # their message says it all
    log.error(f"job {cfg.output_dir} failed: {type(err).__name__}: {err}", exc_info=None if user_error else err)


def _job_return(config: DictConfig) -> JobReturn:
    """A JobReturn filled as ``run_job`` fills it before the task runs (HydraConfig set to ``config``)."""
    task_cfg = copy.deepcopy(config)
    with read_write(task_cfg), open_dict(task_cfg):
        del task_cfg["hydra"]
    hydra_cfg = copy.deepcopy(HydraConfig.instance().cfg)
    return JobReturn(
        overrides=list(OmegaConf.to_container(config.hydra.overrides.task)),
        cfg=task_cfg,
        hydra_cfg=hydra_cfg,
        working_dir=os.getcwd(),  # Hydra does not chdir (hydra.job.chdir=true is refused)
        task_name=str(config.hydra.job.name),
    )


def _with_outcome(template: JobReturn, outcome: dict[str, Any] | BaseException) -> JobReturn:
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


def _standalone(task_cfg: DictConfig) -> DictConfig:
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
        configure_log(first, configs[0].hydra.verbose)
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
    configure_log(OmegaConf.create(merged), configs[0].hydra.verbose)


def _samples_per_epoch(config: DictConfig) -> float:
    """A job's training work per epoch, in recorded samples of its training environments (all splits alike)."""
    total = 0.0
    for name in OmegaConf.select(config, "scenario.train") or []:
        env = config.scenario.envs[name]
        total += float(env.n_trajectories) * float(env.period_s) * float(env.sim.record_hz)
    return total


def _heaviest_first(groups: list[_Group], work) -> list[_Group]:
    """Groups in the order a pool should start them: the longest first (longest-processing-time
    scheduling), renumbered; sweep order among equals.

    A group's time is its epochs times its steps per epoch, and a step of K stacked members costs
    far less than K members' (``python -m pgnn.bench``, flat plane: 0.20 ms a step for one run,
    0.38 ms for 6 members), so the work of a group is its data's samples per epoch, not times its
    members.
    Splitting a group over two processes does not pay for the same reason: measured on Table 1 with
    2 processes, 'all' split into two groups of 3 took as long as the group of 6 and held both.

    Args:
        groups: From ``_make_groups``.
        work: ``_Group -> float``, its training samples per epoch.
    """
    ordered = sorted(groups, key=work, reverse=True)  # stable
    return [_Group(number, g.jobs) for number, g in enumerate(ordered)]


def _make_groups(jobs: list[_Job], max_members: int) -> list[_Group]:
    """Jobs with equal group keys, in sweep order; a bucket larger than ``max_members`` split evenly."""
    buckets: dict[tuple[str, str], list[_Job]] = {}
    for job in jobs:
        buckets.setdefault(job.group_key, []).append(job)
    groups: list[_Group] = []
    for bucket in buckets.values():
        parts = -(-len(bucket) // max_members)
        size, extra = divmod(len(bucket), parts)
        start = 0
        for part in range(parts):
            end = start + size + (part < extra)
            groups.append(_Group(len(groups), bucket[start:end]))
            start = end
    return groups


def _plain(node: Any) -> Any:
    return OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node


def _worker_started() -> None:
    import pgnn  # noqa: F401  the worker follows this process: it exits if the launcher dies (pgnn/lifetime.py)


def _result(future: Future) -> list[JobReturn] | BaseException:
    try:
        return future.result()
    except Exception as err:  # the worker died (killed, out of memory): the group's jobs did not finish
        return err


def _log_group_done(group: _Group, future: Future) -> None:
    outcome = _result(future)
    if isinstance(outcome, BaseException):
        return  # reported with the jobs
    failed = sum(ret.status == JobStatus.FAILED for ret in outcome)
    log.info(f"group {group.number} done: {len(outcome) - failed} of {len(outcome)} jobs completed")


class _Manifest:
    """``<sweep dir>/ensemble_groups.json``: one entry per launch, appended to what earlier launches wrote."""

    def __init__(self, sweep_dir: pathlib.Path, settings: dict[str, Any], jobs: list[_Job], groups: list[_Group]):
        self.path = sweep_dir / MANIFEST_FILE
        self.root = os.path.abspath(sweep_dir)
        self.jobs, self.groups = jobs, groups
        try:
            self.earlier = json.loads(self.path.read_text())["launches"]
        except (OSError, ValueError, KeyError, TypeError):
            self.earlier = []
        self.launch = {"started": datetime.datetime.now().isoformat(timespec="seconds"), **settings}

    def write(self, returns: dict[int, JobReturn]) -> None:
        from pgnn.atomic import write_json_atomic

        def entry(job: _Job) -> dict[str, Any]:
            ret = returns.get(job.num)
            status = None if ret is None else ret.status.name
            if job.finished is not None:
                status = "FINISHED_BEFORE"
            described = {
                "num": job.num,
                "dir": os.path.relpath(str(job.config.hydra.runtime.output_dir), self.root),
                "overrides": list(filter_overrides(job.config.hydra.overrides.task)),
                "status": status,
            }
            if ret is not None and ret.status == JobStatus.FAILED:
                described["error"] = f"{type(ret._return_value).__name__}: {ret._return_value}"
            return described

        grouped = {job.num for group in self.groups for job in group.jobs}
        launch = {
            **self.launch,
            "groups": [
                {"group": g.number, "key": g.jobs[0].group_key[0], "members": [entry(j) for j in g.jobs]}
                for g in self.groups
            ],
            "not_started": [entry(job) for job in self.jobs if job.num not in grouped],
        }
        write_json_atomic(self.path, {"launches": [*self.earlier, launch]})
