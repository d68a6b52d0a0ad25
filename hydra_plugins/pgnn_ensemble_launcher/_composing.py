"""Every job of a launch composed and planned: in this process, or in several when there are many.

The launcher must compose every job before any trains (its groups are made from all of them), and
Hydra's composition costs about 0.3–0.5 s a job here: a launch of 800 jobs spent about 6 minutes
composing before its first group trained. With at least ``JOBS_PER_COMPOSER`` jobs a process, the jobs
are composed in local processes, as Hydra's joblib launcher composes each job in its worker: each
process gets Hydra's singletons (``Singleton.get_state``: the ConfigStore, ...), the HydraContext and
the launch's config, and composes a contiguous share of the jobs; they come back in sweep order, each
exactly the ``Job`` this process would have made.
"""

import logging
import multiprocessing
import pickle
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from hydra.types import HydraContext
from omegaconf import DictConfig

from ._grouping import Job, process_wide_key
from ._hydra_compat import (
    compose_job,
    for_another_process,
    in_this_process,
    job_changes_dir,
    job_hydra_config,
    pickled,
)
from ._worker import job_return, worker_started

log = logging.getLogger(__name__)

# A process costs a few seconds to start (Python, Hydra, torch through pgnn's planning library): below this many
# jobs a process, composing them here is as fast.
JOBS_PER_COMPOSER = 64


def compose_and_plan(hydra_context: HydraContext, config: DictConfig, num: int, overrides: Sequence[str]) -> Job:
    """The job's config as BasicLauncher composes it, its output dir as run_job sets it, and its plan.

    A job that changes its directory, or whose config ``plan_job`` cannot read (not a pgnn training
    config), is not stacked: ``alone`` says why. A pgnn config error (``ConfigError``) is the job's error.
    """
    from pgnn.errors import ConfigError
    from pgnn.training import plan_job

    job_config = compose_job(hydra_context, config, overrides, num)
    with job_hydra_config(job_config):
        template = job_return(job_config)
        if job_changes_dir(job_config):
            return Job(num, job_config, template, None, None, None, alone="hydra.job.chdir=true")
        try:
            # cheap, and rejecting a bad member's config here keeps it from splitting its whole group
            plan = plan_job(job_config)
        except ConfigError as err:
            return Job(num, job_config, template, None, None, err)
        except Exception as err:  # anything it cannot read goes to the path that reads nothing
            why = f"pgnn.training.plan_job cannot read its config ({type(err).__name__}: {err})"
            return Job(num, job_config, template, None, None, None, alone=" ".join(why.split()))
        group_key = (plan.group_key, process_wide_key(job_config))
    return Job(num, job_config, template, group_key, plan.finished, plan.error)


def compose_all(
    hydra_context: HydraContext, config: DictConfig, job_overrides: Sequence[Sequence[str]], first: int, processes: int
) -> tuple[list[Job], int]:
    """Every job (numbered from ``first``) composed and planned, in sweep order, in at most ``processes``
    processes; and how many composed them (1: this one)."""
    numbered = [(first + i, list(overrides)) for i, overrides in enumerate(job_overrides)]
    processes = min(processes, len(numbered) // JOBS_PER_COMPOSER)
    if processes < 2:
        return [compose_and_plan(hydra_context, config, num, overrides) for num, overrides in numbered], 1
    size = -(-len(numbered) // processes)
    shares = [numbered[i : i + size] for i in range(0, len(numbered), size)]
    context = multiprocessing.get_context("spawn")  # as the groups' processes: no state forked
    try:
        initargs = (for_another_process(hydra_context, config),)
        with ProcessPoolExecutor(len(shares), mp_context=context, initializer=_start, initargs=initargs) as pool:
            return [job for share in pool.map(_compose_share, shares) for job in pickle.loads(share)], len(shares)
    except (pickle.PicklingError, BrokenProcessPool) as err:  # what this process holds cannot go to another
        log.warning(f"composing the jobs in this process: the composing processes failed ({type(err).__name__}: {err})")
        return [compose_and_plan(hydra_context, config, num, overrides) for num, overrides in numbered], 1


_COMPOSER: dict = {}


def _start(payload: bytes) -> None:
    """A composing process: it exits with the launcher (``worker_started``, as a group's process does), and has
    Hydra's singletons as in the launcher's, the HydraContext and the launch's config. (pgnn's resolver, which
    names run and sweep directories, is registered by ``compose_and_plan``'s import of the planning library.)"""
    worker_started()
    hydra_context, config = in_this_process(payload)
    _COMPOSER.update(hydra_context=hydra_context, config=config)


def _compose_share(share: list[tuple[int, list[str]]]) -> bytes:
    """The share's jobs, pickled (``pickled``: this process scanned Hydra's plugins too)."""
    return pickled([compose_and_plan(_COMPOSER["hydra_context"], _COMPOSER["config"], num, o) for num, o in share])
