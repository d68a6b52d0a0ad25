"""``hydra.job.chdir=true``: every job works in its own directory, and still shares the one dataset cache.

A relative ``paths.data_dir`` is relative to the directory the command started in (Hydra's
``runtime.cwd``, what ``hydra.utils.to_absolute_path`` resolves against), not to the job's directory:
otherwise each job of a sweep would generate its dataset again inside its run directory.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from helpers.configs import TINY_ENV
from helpers.processes import HANG_GUARD_S


def _run(cwd, module: str, *args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "PGNN_DATA_DIR"}  # the conf's own default path
    command = [sys.executable, "-m", module, "-m", "hydra.job.chdir=true", "hydra.sweep.dir=sweep", *args]
    return subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, timeout=HANG_GUARD_S)


def _datasets(root) -> list[str]:
    return sorted(p.name for p in root.iterdir() if not p.name.startswith("."))


@pytest.mark.slow  # real multiruns
@pytest.mark.parametrize("launcher", ["basic", "ensemble"])
def test_two_training_jobs_that_change_directory_share_one_dataset_under_the_original_cwd(tmp_path, launcher):
    start = tmp_path / "start"  # the directory the command starts in; relative paths below are relative to it
    start.mkdir()
    fast = ["trainer.max_epochs=1", "trainer.compile=false", *TINY_ENV]
    # paths.output_dir relative, paths.data_dir the conf's default: ${paths.output_dir}/datasets
    done = _run(start, "pgnn.train", "paths.output_dir=out", *fast, "seed=0,1", f"hydra/launcher={launcher}")
    assert done.returncode == 0, done.stderr[-3000:]

    cache = start / "out" / "datasets"
    (dataset,) = _datasets(cache)  # one dataset, where the command started
    jobs = sorted(p.parent for p in (start / "sweep").rglob("train.log"))
    assert len(jobs) == 2 and all((job / "results.json").is_file() for job in jobs)
    assert not list((start / "sweep").rglob("datasets"))  # none inside a job's directory
    first, second = (job.joinpath("train.log").read_text() for job in jobs)
    assert f"wrote {cache / dataset}" in first
    assert f"using the cached dataset {cache / dataset}" in second and "wrote " not in second
    if launcher == "ensemble":  # run one at a time, as the basic launcher does, saying why once
        assert done.stdout.count("one at a time, as Hydra's basic launcher does: hydra.job.chdir=true") == 1


@pytest.mark.slow  # a real multirun
def test_two_generate_jobs_that_change_directory_share_one_dataset_under_the_original_cwd(tmp_path):
    # workers does not change the data: both jobs ask for the same dataset
    tiny = ["env.n_trajectories=3", "env.period_s=1", "paths.data_dir=datasets"]
    done = _run(tmp_path, "pgnn.generate", *tiny, "workers=1,2")
    assert done.returncode == 0, done.stderr[-3000:]
    (dataset,) = _datasets(tmp_path / "datasets")
    printed = [line for line in done.stdout.splitlines() if not line.startswith("[")]  # not Hydra's log lines
    assert printed == [str(tmp_path / "datasets" / dataset)] * 2  # each job prints where its dataset is
    assert done.stderr.count(f"using the cached dataset {tmp_path / 'datasets' / dataset}") == 1  # the second job
    assert not list((tmp_path / "sweep").rglob("datasets"))
