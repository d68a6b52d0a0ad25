"""Sweeps through the launchers a researcher uses: joblib on a laptop's cores, submitit locally or on SLURM."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from helpers.configs import TINY_ENV, UNCOMPILED, compose_train
from helpers.paths import REPO
from helpers.processes import HANG_GUARD_S


def _multirun(tmp_path, data_dir, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "pgnn.train",
            "-m",
            *args,
            f"paths.data_dir={data_dir}",
            f"paths.output_dir={tmp_path}",
            "trainer.max_epochs=1",
            UNCOMPILED,
            *TINY_ENV,
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=HANG_GUARD_S,
    )


def _seeds(paths) -> list[int]:
    return sorted(json.loads(p.read_text())["seed"] for p in paths)


@pytest.mark.slow  # a real multirun
def test_joblib_runs_two_jobs_in_parallel_into_one_sweep_and_generates_the_data_once(tmp_path):
    data = tmp_path / "fresh-data"  # nothing cached: both jobs need the same dataset at once
    # workers=2: a loky worker generates with spawn workers (failed: "cannot find context for 'loky'")
    done = _multirun(tmp_path, data, "hydra/launcher=joblib", "hydra.launcher.n_jobs=2", "seed=0,1", "workers=2")
    assert done.returncode == 0, done.stderr[-3000:]
    results = sorted(tmp_path.glob("multirun/*/flat/pgnn/constant/seed*_job*/results.json"))
    assert _seeds(results) == [0, 1]
    assert len({p.parents[4] for p in results}) == 1  # one sweep directory, although each job resolved it
    assert len([d for d in data.iterdir() if not d.name.startswith(".")]) == 1


@pytest.mark.slow  # a real multirun
def test_submitit_local_runs_two_jobs(tmp_path, data_dir):
    done = _multirun(
        tmp_path,
        data_dir,
        "hydra/launcher=submitit_local",
        f"hydra.launcher.timeout_min={HANG_GUARD_S // 60}",
        "seed=0,1",
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert _seeds(tmp_path.glob("multirun/*/flat/pgnn/constant/seed*_job*/results.json")) == [0, 1]


@pytest.mark.slow  # a real multirun
def test_experiment_sweep_layout_names_jobs_by_their_overrides(tmp_path, data_dir):
    tiny_incline = [o.replace("flat_horizontal", "incline_horizontal") for o in TINY_ENV]
    done = _multirun(
        tmp_path,
        data_dir,
        "experiment=table2",
        "scenario=flat_to_incline",  # fixed instead of swept, so the tiny incline env can be set
        "~hydra.sweeper.params.scenario",
        "hydra.sweeper.params.model=pgnn",
        "hydra.sweeper.params.seed=0",
        *tiny_incline,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    (result,) = tmp_path.glob("multirun/table2/*/*/results.json")
    assert result.parent.name == "scenario=flat_to_incline,model=pgnn,seed=0"
    assert json.loads(result.read_text())["test_envs"] == ["incline_horizontal"]


def test_slurm_launcher_config_composes_with_the_documented_settings():
    cfg = compose_train(
        "hydra/launcher=slurm", "hydra.launcher.partition=gpu", "hydra.launcher.gpus_per_node=1", hydra=True
    )
    launcher = cfg.hydra.launcher
    assert launcher._target_.endswith("SlurmLauncher")
    assert (launcher.partition, launcher.gpus_per_node, launcher.cpus_per_task) == ("gpu", 1, 1)
    assert launcher.timeout_min == 180 and launcher.mem_gb == 4
    plain = compose_train("hydra/launcher=submitit_slurm", hydra=True)
    assert plain.hydra.launcher._target_.endswith("SlurmLauncher")


@pytest.mark.parametrize(
    ("experiment", "params", "jobs"),
    [
        ("table1", {"scenario": "flat,incline,all", "model": "ffnn,pgnn", "seed": "0,1,2,3,4,5,6,7,8,9"}, 60),
        (
            "table2",
            {"scenario": "flat_to_incline,incline_to_flat", "model": "ffnn,pgnn", "seed": "0,1,2,3,4,5,6,7,8,9"},
            40,
        ),
        ("lambda_ablation", {"scenario": "flat,incline", "lambda_schedule": "constant,warm,cold"}, 72),
        (
            "baselines",
            {"scenario": "flat,incline,all,flat_to_incline,incline_to_flat", "model": "constant,linear,rigid_body"},
            15,
        ),
    ],
)
def test_experiments_define_the_paper_sweeps(experiment, params, jobs):
    cfg = compose_train(f"experiment={experiment}", hydra=True)
    sweep = cfg.hydra.sweeper.params
    for key, value in params.items():
        assert sweep[key] == value
    count = 1
    for value in sweep.values():
        count *= len(str(value).split(","))
    assert count == jobs
    assert cfg.experiment_name == experiment
    assert cfg.lambda_schedule.value == 50.0 if experiment in ("table1", "table2") else True
    assert cfg.data.batch_size == 16 and cfg.callbacks.early_stopping.patience == 20


def test_two_sweeps_started_together_get_different_directories():
    code = "from pgnn.training import run_id; print(run_id())"
    procs = [
        subprocess.Popen([sys.executable, "-c", code], cwd=REPO, stdout=subprocess.PIPE, text=True) for _ in range(2)
    ]
    ids = [p.communicate()[0].strip() for p in procs]
    assert ids[0] != ids[1] and all(ids)
