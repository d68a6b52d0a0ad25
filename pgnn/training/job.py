"""A job's directory: planning a job, claiming its directory to train in, and cleaning up after a failed start.

``plan_job`` is what the ensemble launcher asks before it groups a sweep's jobs; ``claim`` is what a
group asks of each member before it trains: the lock (another process may train the job), a result
already there, an interrupted attempt to resume.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import pathlib
from typing import Any

import hydra
from omegaconf import DictConfig

from pgnn import locks
from pgnn.errors import ConfigError
from pgnn.modules.checkpoint import read_checkpoint
from pgnn.run_dir import RunDir
from pgnn.training.checks import build_schedule, check_config
from pgnn.training.identity import member_group_key, run_config_hash

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class JobPlan:
    """What a launcher needs to know of a job before it runs it.

    Attributes:
        group_key: ``member_group_key``: jobs with equal keys can train as one group.
        config_hash: ``run_config_hash``: names the job's result.
        finished: The results of a run already finished in the job's directory with this config, else None.
        error: What ``check_config`` and the λ schedule reject (a finished job is not checked), else None.
    """

    group_key: str
    config_hash: str
    finished: dict | None
    error: ConfigError | None


def plan_job(cfg: DictConfig) -> JobPlan:
    """The job of ``cfg`` (its ``output_dir`` resolvable): its group, its hash, a finished result, a config error."""
    config_hash = run_config_hash(cfg)
    finished = RunDir(pathlib.Path(cfg.output_dir)).finished_results(config_hash)
    error = None
    if finished is None:  # a finished job is not run again: its config needs no check
        try:
            check_config(cfg)
            build_schedule(cfg)
        except ConfigError as err:
            error = err
    return JobPlan(group_key=member_group_key(cfg), config_hash=config_hash, finished=finished, error=error)


def on_job_failed(cfg: DictConfig) -> None:
    """After a job failed to start: remove its directory if it holds only bookkeeping (and parents left empty)."""
    outputs = hydra.utils.to_absolute_path(str(cfg.paths.output_dir))  # the original cwd's, also with chdir
    RunDir(pathlib.Path(cfg.output_dir)).remove_if_no_result(pathlib.Path(outputs))


@dataclasses.dataclass
class Member:
    """One run of a group being trained."""

    index: int  # in the caller's list
    cfg: DictConfig
    out_dir: pathlib.Path
    config_hash: str
    resume: str | None = None
    resume_epoch: int | None = None

    @property
    def run_dir(self) -> RunDir:
        return RunDir(self.out_dir)


def claim(m: Member, held: contextlib.ExitStack) -> dict[str, Any] | Exception | None:
    """Make and lock ``m``'s directory (the lock joins ``held``) and find what to resume from.

    Returns:
        None when ``m`` is to be trained, else its outcome: ``{"status": "busy", ...}`` (another process
        trains it), the results it already finished with, or the error of its checkpoint to resume.
    """
    m.out_dir.mkdir(parents=True, exist_ok=True)
    run_dir = m.run_dir
    try:
        held.enter_context(locks.exclusive(run_dir.lock_file, wait=False))
    except locks.LockHeld as busy:
        log.warning(
            "skipping %s: another process is training this job (pid %s on %s since %s); its files were not touched",
            m.out_dir,
            busy.holder.get("pid", "?"),
            busy.holder.get("host", "?"),
            busy.holder.get("since", "?"),
        )
        return {"status": "busy", "held_by": busy.holder}
    finished = run_dir.finished_results(m.config_hash)
    if finished is not None:
        log.info("skipping %s: it already finished with this config", m.out_dir)
        return finished
    try:
        m.resume = m.cfg.resume if m.cfg.resume is not None else run_dir.previous_attempt(m.config_hash)
        if m.resume is not None:
            m.resume_epoch = int(read_checkpoint(m.resume)["epoch"])  # a bad file fails here, naming it
            log.info("resuming %s from %s", m.out_dir, m.resume)
    except Exception as err:  # CheckpointError: this member alone
        return err
    return None
