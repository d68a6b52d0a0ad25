"""``hydra/launcher=ensemble``: a sweep's jobs trained in groups of compatible members.

    python -m pgnn.train -m experiment=table1 hydra/launcher=ensemble [hydra.launcher.n_jobs=4]

The launcher composes every job's config as Hydra's basic launcher does (in several local processes when
there are many: ``_composing``), asks
``pgnn.training.plan_job`` for its group key, a finished result and a config error, puts the jobs whose
keys agree (and whose ``hydra.job.env_set`` and ``hydra.callbacks`` agree: they apply to a whole
process) into one group of at most ``max_members`` (``_grouping``), and trains each group with
``pgnn.training.train_group`` in one process (``_worker``): up to ``n_jobs`` local processes at once
(``executor: local``), or one submitit job per group (``executor: submitit``). Groups start
heaviest first (the most training samples per epoch), so the processes end close together.

A job keeps what the basic launcher gives it: its directory, ``.hydra/{config,hydra,overrides}.yaml``
(written as ``hydra.core.utils.run_job`` writes them, by the process that trains the group, when the
group starts), ``train.log`` and what ``train`` writes there (TensorBoard, checkpoints,
results.json). One process trains all members of a group, so its log lines go to the console and
to every member's ``train.log`` (a line about one job names that job's directory).
``<sweep dir>/ensemble_groups.json`` lists every launch's groups with their members' directories
and, once they are done, each job's status (``_manifest``).

A job that already finished with the same config is not started again (its files are left as they
are). A job whose settings pgnn's config checks or its λ schedule reject fails before a
directory is made (as ``pgnn.train.main`` leaves none). A job that fails while its group trains
fails alone: the group's members are then trained one by one, so the finished ones are skipped and
the others resume or start. Each failed job is a FAILED ``JobReturn`` (the other jobs and groups go
on), and Hydra reports the first one once every group is done.

Only ``pgnn.train``'s jobs are stacked (the worker calls ``pgnn.training.train_group``; the task
function only reaches ``hydra.callbacks``). Any other job runs one at a time in the launcher's process
through ``hydra.core.utils.run_job``, exactly as Hydra's basic launcher runs it (same returns, output
dirs, ``.hydra`` files, logging and working directory), and one log line says why it is not stacked:

- another task function (any Hydra app): the whole launch, composed job by job as the basic launcher does;
- ``hydra.job.chdir=true``: each job changes into its own directory, and a group's jobs share one
  process (a relative ``paths.data_dir`` still names the cache in the original working directory);
- a job whose config ``plan_job`` cannot read (not a pgnn training config): that job, after the groups,
  listed under ``one_at_a_time`` in ``ensemble_groups.json``.

So the launcher passes Hydra's own launcher suites (``tests/test_launcher_conformance.py``). What it
repeats of Hydra's internals is in ``_hydra_compat``.
"""

# No ``from __future__ import annotations``: Hydra's plugin scan runs this module without entering
# it in sys.modules, where dataclasses look up string annotations.
import logging
import multiprocessing
import os
import pathlib
import sys
from collections.abc import Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from hydra.core.utils import JobReturn, JobStatus
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf

from ._composing import compose_all
from ._grouping import Group, heaviest_first, make_groups, samples_per_epoch
from ._hydra_compat import (
    compose_job,
    job_changes_dir,
    job_error,
    run_job_here,
    shown,
    shown_overrides,
    start_launch,
)
from ._manifest import Manifest
from ._worker import (
    PGNN_TASK,
    GroupRun,
    TaskFunctionByName,
    task_function_name,
    with_outcome,
    worker_started,
)

# pgnn itself (torch, Lightning) is imported where it is used: Hydra imports this module whenever it
# looks for plugins, also in processes that never launch a sweep.

log = logging.getLogger(__name__)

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
        assert self.config is not None and self.hydra_context is not None
        start_launch(self.config)
        sweep_dir = pathlib.Path(str(self.config.hydra.sweep.dir))
        sweep_dir.mkdir(parents=True, exist_ok=True)
        log.info(f"Ensemble launcher: {len(job_overrides)} jobs, sweep output dir: {sweep_dir}")
        reason = self._why_not_stacked()
        if reason is not None:
            log.info(f"running the jobs one at a time, as Hydra's basic launcher does: {reason}")
            return [self._run_alone(initial_job_idx + i, overrides) for i, overrides in enumerate(job_overrides)]
        jobs, composers = compose_all(
            self.hydra_context, self.config, job_overrides, initial_job_idx, self._composers()
        )
        if composers > 1:
            log.info(f"composed the {len(jobs)} jobs in {composers} local processes")
        returns: dict[int, JobReturn] = {}
        to_train, alone = [], []
        for job in jobs:
            line = " ".join(shown_overrides(job.config))
            if job.alone is not None:
                log.info(f"\t#{job.num} : {line} (not stacked, runs alone as the basic launcher runs it: {job.alone})")
                alone.append(job)
            elif job.finished is not None:
                log.info(f"\t#{job.num} : {line} (finished before: not started again)")
                returns[job.num] = with_outcome(job.template, job.finished)
            elif job.error is not None:
                log.error(f"\t#{job.num} : {line} (not started: {job.error})")
                returns[job.num] = with_outcome(job.template, job.error)
            else:
                log.info(f"\t#{job.num} : {line}")
                to_train.append(job)
        groups = heaviest_first(
            make_groups(to_train, self.max_members), lambda group: samples_per_epoch(group.jobs[0].config)
        )
        for group in groups:
            members = ", ".join(f"#{job.num}" for job in group.jobs)
            log.info(f"\tgroup {group.number} ({len(group.jobs)} members): {members}")
        manifest = Manifest(sweep_dir, self._description(), jobs, groups)
        manifest.write(returns)
        try:
            self._train_groups(groups, returns)
            for job in alone:  # after the groups: they train in other processes, these in this one
                returns[job.num] = run_job_here(self.hydra_context, self.task_function, self.config, job.config)
        finally:
            manifest.write(returns)
        for job in jobs:
            ret = returns[job.num]
            if ret.status == JobStatus.FAILED and job.error is None:
                error = job_error(ret)
                log.error(f"#{job.num} failed ({type(error).__name__}: {error}): {job.config.hydra.runtime.output_dir}")
        return [returns[job.num] for job in jobs]

    def _why_not_stacked(self) -> str | None:
        """Why no job of this launch can be stacked (they then run one at a time), or None."""
        name = task_function_name(self.task_function)
        if name != PGNN_TASK:
            shown = ".".join(name) if name is not None else f"a {type(self.task_function).__qualname__} object"
            return f"the task function is {shown}, not {'.'.join(PGNN_TASK)} (only pgnn's training jobs stack)"
        if job_changes_dir(self.config):
            return "hydra.job.chdir=true (each job works in its own directory; a group's jobs share one process)"
        return None

    def _run_alone(self, num: int, overrides: Sequence[str]) -> JobReturn:
        """A job composed and run in this process as ``BasicLauncher.launch`` composes and runs it."""
        assert self.hydra_context is not None and self.config is not None and self.task_function is not None
        log.info(f"\t#{num} : {' '.join(shown(overrides))}")
        config = compose_job(self.hydra_context, self.config, overrides, num)
        return run_job_here(self.hydra_context, self.task_function, self.config, config)

    def _train_groups(self, groups: list[Group], returns: dict[int, JobReturn]) -> None:
        """Train ``groups`` on the executor; each member's JobReturn into ``returns`` (by job number)."""
        if not groups:
            return
        outcomes = self._run_local(groups) if self.executor == "local" else self._run_submitit(groups)
        for group, outcome in zip(groups, outcomes, strict=True):
            if isinstance(outcome, BaseException):
                log.error(f"group {group.number} did not finish: {type(outcome).__name__}: {outcome}")
                outcome = [with_outcome(job.template, outcome) for job in group.jobs]
            for job, ret in zip(group.jobs, outcome, strict=True):
                returns[job.num] = ret

    def _check_settings(self) -> None:
        """A bad launcher setting ends the sweep with one line naming it (exit status 2, as pgnn.train.main)."""
        error = None
        if self.executor not in EXECUTORS:
            error = f"hydra.launcher.executor = {self.executor!r} is invalid: allowed {list(EXECUTORS)}"
        for key, value in (("n_jobs", self.n_jobs), ("max_members", self.max_members)):
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
                error = f"hydra.launcher.{key} = {value!r} is invalid: must be an integer >= 1"
        if error is not None:
            print(f"error: {error}", file=sys.stderr)
            sys.exit(2)

    def _processes(self, groups: int) -> int:
        return max(1, min(self.n_jobs or _cores(), groups))

    def _composers(self) -> int:
        """Local processes that may compose the jobs (``_composing``): ``n_jobs`` for the local executor, else
        this machine's cores (submitit's ``n_jobs`` counts cluster tasks)."""
        return (self.n_jobs or _cores()) if self.executor == "local" else _cores()

    def _group_run(self) -> GroupRun:
        assert self.task_function is not None
        return GroupRun(TaskFunctionByName(self.task_function))

    def _description(self) -> dict[str, Any]:
        where = self.executor if self.executor == "local" else f"submitit ({self.cluster or 'auto'})"
        return {"executor": where, "n_jobs": self.n_jobs, "max_members": self.max_members}

    def _run_local(self, groups: list[Group]) -> list[list[JobReturn] | BaseException]:
        processes = self._processes(len(groups))
        log.info(f"training {len(groups)} groups in {processes} local processes")
        context = multiprocessing.get_context("spawn")
        pool = ProcessPoolExecutor(max_workers=processes, mp_context=context, initializer=worker_started)
        try:
            futures = {pool.submit(self._group_run(), g.number, [j.config for j in g.jobs]): g for g in groups}
            for future in as_completed(futures):
                _log_group_done(futures[future], future)
            return [_result(future) for future in futures]
        finally:
            pool.shutdown(cancel_futures=True)  # interrupted: groups not started yet never start

    def _run_submitit(self, groups: list[Group]) -> list[list[JobReturn] | BaseException]:
        import submitit  # only this executor needs it (pgnn[launchers])

        assert self.config is not None
        executor = submitit.AutoExecutor(folder=self.submitit_folder, cluster=self.cluster)
        parameters = {**self.submitit_parameters, "name": str(self.config.hydra.job.name)}
        if self.n_jobs is not None:
            parameters["slurm_array_parallelism"] = self.n_jobs
        executor.update_parameters(**parameters)
        submitted = executor.map_array(
            self._group_run(), [g.number for g in groups], [[j.config for j in g.jobs] for g in groups]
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


def _cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def _result(future: Future) -> list[JobReturn] | BaseException:
    try:
        return future.result()
    except Exception as err:  # the worker died (killed, out of memory): the group's jobs did not finish
        return err


def _log_group_done(group: Group, future: Future) -> None:
    outcome = _result(future)
    if isinstance(outcome, BaseException):
        return  # reported with the jobs
    failed = sum(ret.status == JobStatus.FAILED for ret in outcome)
    log.info(f"group {group.number} done: {len(outcome) - failed} of {len(outcome)} jobs completed")
