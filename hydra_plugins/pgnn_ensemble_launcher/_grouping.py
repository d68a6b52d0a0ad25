"""Which jobs of a sweep train together, and in which order the groups start (heaviest first)."""

import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from hydra.core.utils import JobReturn
from omegaconf import DictConfig, OmegaConf

# Applied to a whole process, so the jobs of one group must agree on them.
PROCESS_WIDE_SETTINGS = ("job.env_set", "callbacks")


@dataclass
class Job:
    """One job of the sweep, composed as Hydra composes it, and what the launcher decided for it."""

    num: int
    config: DictConfig  # the full config; hydra.runtime.output_dir set as run_job sets it
    template: JobReturn  # cfg, hydra_cfg, overrides ... as run_job fills them, without a status
    group_key: tuple[str, str] | None  # (pgnn's member group key, the process-wide hydra settings)
    finished: dict | None  # results of an earlier run of this config in its directory
    error: Exception | None  # rejected by pgnn's config checks
    alone: str | None = None  # why it is not stacked: it runs by itself, as Hydra's basic launcher runs it


@dataclass
class Group:
    number: int
    jobs: list[Job]


def process_wide_key(config: DictConfig) -> str:
    """The job's ``hydra.job.env_set`` and ``hydra.callbacks``: jobs of one process must agree on them."""
    process_wide = {k: _plain(OmegaConf.select(config, f"hydra.{k}")) for k in PROCESS_WIDE_SETTINGS}
    return json.dumps(process_wide, sort_keys=True, default=str)


def make_groups(jobs: list[Job], max_members: int) -> list[Group]:
    """Jobs with equal group keys, in sweep order; a bucket larger than ``max_members`` split evenly."""
    buckets: dict[tuple[str, str], list[Job]] = {}
    for job in jobs:
        buckets.setdefault(job.group_key, []).append(job)
    groups: list[Group] = []
    for bucket in buckets.values():
        parts = -(-len(bucket) // max_members)
        size, extra = divmod(len(bucket), parts)
        start = 0
        for part in range(parts):
            end = start + size + (part < extra)
            groups.append(Group(len(groups), bucket[start:end]))
            start = end
    return groups


def heaviest_first(groups: list[Group], work: Callable[[Group], float]) -> list[Group]:
    """Groups in the order a pool should start them: the longest first (longest-processing-time
    scheduling), renumbered; sweep order among equals.

    A group's time is its epochs times its steps per epoch, and a step of K stacked members costs
    far less than K members' (``python -m pgnn.bench``, flat plane: 0.20 ms a step for one run,
    0.38 ms for 6 members), so the work of a group is its data's samples per epoch, not times its
    members.
    Splitting a group over two processes does not pay for the same reason: measured on Table 1 with
    2 processes, 'all' split into two groups of 3 took as long as the group of 6 and held both.

    Args:
        groups: From ``make_groups``.
        work: ``Group -> float``, its training samples per epoch.
    """
    ordered = sorted(groups, key=work, reverse=True)  # stable
    return [Group(number, g.jobs) for number, g in enumerate(ordered)]


def samples_per_epoch(config: DictConfig) -> float:
    """A job's training work per epoch, in recorded samples of its training environments (all splits alike)."""
    total = 0.0
    for name in OmegaConf.select(config, "scenario.train") or []:
        env = config.scenario.envs[name]
        total += float(env.n_trajectories) * float(env.period_s) * float(env.sim.record_hz)
    return total


def _plain(node: Any) -> Any:
    return OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node
