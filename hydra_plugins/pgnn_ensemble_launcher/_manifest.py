"""``<sweep dir>/ensemble_groups.json``: every launch's groups, their members' directories and statuses.

A launch whose jobs all run one at a time (another task function, ``hydra.job.chdir=true``) writes none,
as Hydra's basic launcher would not. Launches into one sweep directory may run at once (slices of a sweep
side by side): each write reads the file again under a lock and replaces this launch's own entry (its ``id``),
so no launch's entry is lost to another's.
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
    """``<sweep dir>/ensemble_groups.json``: one entry per launch, after those of the launches before it."""

    def __init__(self, sweep_dir: pathlib.Path, settings: dict[str, Any], jobs: list[Job], groups: list[Group]):
        self.path = sweep_dir / MANIFEST_FILE
        self.root = os.path.abspath(sweep_dir)
        self.jobs, self.groups = jobs, groups
        from pgnn.training.identity import run_id  # pgnn's, once a launch has jobs to train

        started = datetime.datetime.now().isoformat(timespec="seconds")
        self.launch = {"id": run_id(), "started": started, **settings}

    def write(self, returns: dict[int, JobReturn]) -> None:
        """This launch's entry with the statuses in ``returns`` (by job number): in its place among the launches
        the file holds now, or after them the first time."""
        from pgnn.atomic import write_json_atomic
        from pgnn.locks import exclusive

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
        with exclusive(self.path.with_name(self.path.name + ".lock")):
            launches = self._launches()
            mine = [i for i, entry in enumerate(launches) if entry.get("id") == launch["id"]]
            if mine:
                launches[mine[0]] = launch
            else:
                launches.append(launch)
            write_json_atomic(self.path, {"launches": launches})

    def _launches(self) -> list[dict[str, Any]]:
        """The launches the file holds (none where it is missing or unreadable)."""
        try:
            launches = json.loads(self.path.read_text())["launches"]
        except (OSError, ValueError, KeyError, TypeError):
            return []
        return [entry for entry in launches if isinstance(entry, dict)] if isinstance(launches, list) else []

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
