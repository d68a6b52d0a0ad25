"""Job directories as ``python -m pgnn.train -m`` leaves them (.hydra/config.yaml, results.json), for report tests."""

from __future__ import annotations

import json
import pathlib

from pgnn.results import RESULTS_FORMAT_VERSION, ROLLOUTS_FILE, ROLLOUTS_FORMAT_VERSION

PAPER_SCHEDULE = {"name": "constant", "value": 50}


def write_job(
    root: pathlib.Path,
    scenario: str,
    model: str,
    seed: int,
    test: dict,
    schedule=PAPER_SCHEDULE,
    *,
    penalty: bool = True,
    envs: tuple[list[str], list[str]] | None = None,
):
    """A job directory as ``python -m pgnn.train -m`` leaves it: .hydra/config.yaml and results.json.

    ``penalty=False`` leaves out the ``penalty`` block (as a baseline that trains no network may);
    ``envs`` are the train and test environments, when the results name them.
    """
    job = root / scenario / model / f"{schedule['name']}_{schedule['value']}" / f"seed{seed}"
    (job / ".hydra").mkdir(parents=True)
    config = {"scenario": {"name": scenario}, "model": {"name": model}, "seed": seed, "regime": {"regime": "smooth"}}
    (job / ".hydra" / "config.yaml").write_text(json.dumps(config))  # JSON is YAML
    results = {
        "status": "ok",
        "format_version": RESULTS_FORMAT_VERSION,
        "scenario": scenario,
        "regime": "smooth",
        "model": model,
        "penalty": {"used": model == "pgnn", "kind": "hinge", "second_order": False},
        "lambda_schedule": schedule,
        "seed": seed,
        "split_seed": 0,
        "batch_size": 256,
        "dataset_hashes": {"flat_horizontal": "0123456789ab"},
        "epochs_run": 10,
        "best_epoch": 9,
        "wall_time_s": 1.0,
        "throughput_samples_per_s": 1e4,
        "group": {"members": 1, "member_dirs": [str(job)], "member_samples_per_s": 1e4},
        "test": test,
    }
    if not penalty:
        del results["penalty"]
    if envs is not None:
        results["train_envs"], results["test_envs"] = envs
    (job / "results.json").write_text(json.dumps(results))
    return job


def write_multirun(root: pathlib.Path, *task: str) -> None:
    (root / "multirun.yaml").write_text(json.dumps({"hydra": {"overrides": {"task": list(task)}}}))


def write_rollouts(job: pathlib.Path, mean: dict, *, checkpoint: str = "") -> None:
    """A rollouts.json as ``python -m pgnn.rollouts`` writes it (two test trajectories)."""
    env_settings = {"timestep_s": 0.001, "integrator": "implicitfast", "divergence_threshold_mm": 50.0}
    rollouts = {
        "format_version": ROLLOUTS_FORMAT_VERSION,
        "checkpoint": checkpoint,
        "config_hash": None,  # as the hand-made results.json: none
        "settings": {"horizons": [1, 10, 100], "stride": 10, "threshold_m": 0.05, "trajectories": None},
        "n_trajectories": 2,
        "mean": mean,
        "per_env": {"flat_horizontal": {"env": "flat_horizontal", "settings": env_settings, "mean": mean}},
    }
    (job / ROLLOUTS_FILE).write_text(json.dumps(rollouts))
