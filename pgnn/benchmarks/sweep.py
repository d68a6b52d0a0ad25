"""Sweep wall time: the same experiment sweeps run one job at a time and with joblib.

Both modes run the real command (``python -m pgnn.train -m experiment=<name> ...``) in a
subprocess: Hydra's basic launcher runs the jobs one after the other in that process,
``hydra/launcher=joblib`` runs ``jobs`` of them at a time in worker processes (one torch
thread each). The datasets every job needs are generated before either mode is timed,
so both time training only, and every job must end with an ``ok`` results.json.
"""

from __future__ import annotations

import pathlib
import subprocess
import sys
import time

from hydra.core.global_hydra import GlobalHydra

from pgnn.benchmarks.training import compose_train
from pgnn.data.dataset import load_dataset
from pgnn.run_dir import find_run_dirs


def sweep_scenarios(experiment: str, overrides: list[str]) -> list[str]:
    """The scenarios the sweep's jobs use: a ``scenario=`` override, else the experiment's sweeper params."""
    chosen = [item.split("=", 1)[1] for item in overrides if item.startswith("scenario=")]
    if chosen:
        return chosen[-1].split(",")
    cfg = compose_train(f"experiment={experiment}")
    params = cfg.hydra.sweeper.params or {}
    swept = params.get("scenario")
    return str(swept).split(",") if swept is not None else [str(cfg.scenario.name)]


def prepare_datasets(experiment: str, overrides: list[str]) -> None:
    """Generate (or find cached) every dataset the experiment's jobs read, so no timed job generates one."""
    for scenario in sweep_scenarios(experiment, overrides):
        cfg = compose_train(f"experiment={experiment}", *overrides, f"scenario={scenario}")
        for env in cfg.scenario.envs.values():
            load_dataset(env, data_dir=cfg.paths.data_dir, workers=int(cfg.workers))
    GlobalHydra.instance().clear()


def run_sweep(experiment: str, overrides: list[str], *, sweep_dir: pathlib.Path, jobs: int) -> dict:
    """Run one experiment sweep to completion; wall seconds and the number of finished jobs.

    ``jobs`` = 1 uses Hydra's basic launcher; more uses ``hydra/launcher=joblib`` with that
    many jobs. Raises RuntimeError if the command fails or a job did not finish ``ok``.
    """
    launcher = [] if jobs == 1 else ["hydra/launcher=joblib", f"hydra.launcher.n_jobs={jobs}"]
    command = [
        sys.executable,
        "-m",
        "pgnn.train",
        "-m",
        f"experiment={experiment}",
        *overrides,
        *launcher,
        f"hydra.sweep.dir={sweep_dir}",
    ]
    started = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True)
    seconds = time.perf_counter() - started
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} failed ({done.returncode}):\n{done.stderr[-3000:]}")
    statuses = [(run.read_results() or {}).get("status") for run in find_run_dirs(sweep_dir)]
    if not statuses or any(status != "ok" for status in statuses):
        raise RuntimeError(f"sweep {experiment} in {sweep_dir}: job statuses {statuses}")
    return {"seconds": seconds, "runs": len(statuses)}


def compare(experiments: list[str], overrides: list[str], *, jobs: int, output_dir: pathlib.Path) -> dict:
    """Wall time of the experiments' sweeps sequentially and with ``jobs`` joblib jobs, and the speed-up.

    Each experiment runs sequentially and then in parallel before the next starts, so a
    drift in the machine's speed affects both modes alike.
    """
    per_experiment = {}
    for experiment in experiments:
        prepare_datasets(experiment, overrides)
        sequential = run_sweep(experiment, overrides, sweep_dir=output_dir / "sequential" / experiment, jobs=1)
        parallel = run_sweep(experiment, overrides, sweep_dir=output_dir / "parallel" / experiment, jobs=jobs)
        if sequential["runs"] != parallel["runs"]:
            raise RuntimeError(f"{experiment}: {sequential['runs']} jobs sequentially, {parallel['runs']} in parallel")
        per_experiment[experiment] = {
            "runs": sequential["runs"],
            "sequential_s": sequential["seconds"],
            "parallel_s": parallel["seconds"],
        }
    sequential_s = sum(row["sequential_s"] for row in per_experiment.values())
    parallel_s = sum(row["parallel_s"] for row in per_experiment.values())
    return {
        "jobs": jobs,
        "overrides": overrides,
        "experiments": per_experiment,
        "runs": sum(row["runs"] for row in per_experiment.values()),
        "sequential_s": sequential_s,
        "parallel_s": parallel_s,
        "speedup": sequential_s / parallel_s,
    }
