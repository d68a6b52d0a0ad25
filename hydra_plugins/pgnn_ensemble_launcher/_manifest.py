"""``<sweep dir>/ensemble_groups.json``: every launch's groups, their members' directories and statuses.

A launch whose jobs all run one at a time (another task function, ``hydra.job.chdir=true``) writes none,
as Hydra's basic launcher would not.
"""

import datetime
import json
import os
import pathlib
from typing import Any

from hydra.core.utils import JobReturn, JobStatus

from ._grouping import Group, Job
from ._hydra_compat import job_error, shown_overrides

MANIFEST_FILE = "ensemble_groups.json"  # in the sweep directory


class Manifest:
    """``<sweep dir>/ensemble_groups.json``: one entry per launch, appended to what earlier launches wrote."""

    def __init__(self, sweep_dir: pathlib.Path, settings: dict[str, Any], jobs: list[Job], groups: list[Group]):
        self.path = sweep_dir / MANIFEST_FILE
        self.root = os.path.abspath(sweep_dir)
        self.jobs, self.groups = jobs, groups
        try:
            self.earlier = json.loads(self.path.read_text())["launches"]
        except (OSError, ValueError, KeyError, TypeError):
            self.earlier = []
        self.launch = {"started": datetime.datetime.now().isoformat(timespec="seconds"), **settings}

    def write(self, returns: dict[int, JobReturn]) -> None:
        """This launch's entry with the statuses in ``returns`` (by job number), after the earlier ones."""
        from pgnn.atomic import write_json_atomic

        grouped = {job.num for group in self.groups for job in group.jobs}
        alone = [job for job in self.jobs if job.alone is not None]
        launch = {
            **self.launch,
            "groups": [
                {"group": g.number, "key": g.jobs[0].group_key[0], "members": [self._entry(j, returns) for j in g.jobs]}
                for g in self.groups
            ],
            "not_started": [
                self._entry(job, returns) for job in self.jobs if job.num not in grouped and job.alone is None
            ],
        }
        if alone:  # jobs the launcher could not stack, run one at a time in the launcher's process
            launch["one_at_a_time"] = [{**self._entry(job, returns), "why": job.alone} for job in alone]
        write_json_atomic(self.path, {"launches": [*self.earlier, launch]})

    def _entry(self, job: Job, returns: dict[int, JobReturn]) -> dict[str, Any]:
        ret = returns.get(job.num)
        status = None if ret is None else ret.status.name
        if job.finished is not None:
            status = "FINISHED_BEFORE"
        described = {
            "num": job.num,
            "dir": os.path.relpath(str(job.config.hydra.runtime.output_dir), self.root),
            "overrides": shown_overrides(job.config),
            "status": status,
        }
        if ret is not None and ret.status == JobStatus.FAILED:
            error = job_error(ret)
            described["error"] = f"{type(error).__name__}: {error}"
        return described
