"""Rollouts: the same runs and test trajectories rolled out one run at a time and in lockstep.

``runs`` PGNN runs (seeds 0 … runs-1, trained for one epoch as one stacked group on the bench's
data, uncompiled: only their rollouts are timed) are rolled out on the first ``trajectories`` test
trajectories each, first one at a time (``pgnn.rollouts.evaluate_run``, what ``python -m
pgnn.rollouts`` did before lockstep), then all together (``evaluate_runs``), in this process on
one torch thread as the command does. Both write the same rollouts.json but for the wall time, to
float32 rounding (``max_relative_difference``: over every number in them).
"""

from __future__ import annotations

import copy
import json
import pathlib
import time

import torch
from omegaconf import OmegaConf, open_dict

from pgnn.benchmarks.training import compose_train

QUICK = {"runs": 2, "trajectories": 1}
FULL = {"runs": 40, "trajectories": 2}


def train_runs(overrides: list[str], *, runs: int, output_dir: pathlib.Path) -> list[pathlib.Path]:
    """``runs`` one-epoch PGNN run directories, as ``python -m pgnn.train`` leaves them (config included)."""
    from pgnn.training import train_group

    dirs = [output_dir / str(seed) for seed in range(runs)]
    common = [*overrides, "model=pgnn", "trainer.max_epochs=1", "callbacks.early_stopping=null"]
    cfgs = [
        compose_train(*common, "trainer.compile=false", f"seed={seed}", f"output_dir={d}", f"paths.output_dir={d}")
        for seed, d in enumerate(dirs)
    ]
    failed = [r for r in train_group(cfgs) if isinstance(r, Exception)]
    if failed:
        raise RuntimeError(f"a run of the rollouts benchmark failed: {failed[0]}")
    for cfg, d in zip(cfgs, dirs, strict=True):
        task = copy.deepcopy(cfg)
        with open_dict(task):
            del task["hydra"]  # as Hydra saves a job's config
        (d / ".hydra").mkdir(parents=True, exist_ok=True)
        OmegaConf.save(task, d / ".hydra" / "config.yaml")
    return dirs


def compare(overrides: list[str], *, runs: int, trajectories: int, output_dir: pathlib.Path) -> dict:
    """``{runs, trajectories, single_runs_per_s, lockstep_runs_per_s, speedup, single_s, lockstep_s,
    max_relative_difference}``."""
    from pgnn.training.rollouts import evaluate_run, evaluate_runs

    dirs = train_runs(overrides, runs=runs, output_dir=output_dir)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as python -m pgnn.rollouts
    try:
        started = time.perf_counter()
        alone = [evaluate_run(d, trajectories=trajectories) for d in dirs]
        single_s = time.perf_counter() - started
        started = time.perf_counter()
        together = dict(evaluate_runs(dirs, trajectories=trajectories))
        lockstep_s = time.perf_counter() - started
    finally:
        torch.set_num_threads(threads)
    failed = [r for r in together.values() if isinstance(r, Exception)]
    if failed:
        raise RuntimeError(f"a lockstep rollout of the benchmark failed: {failed[0]}")
    difference = max(_relative_difference(a, together[d]) for a, d in zip(alone, dirs, strict=True))
    return {
        "runs": runs,
        "trajectories": trajectories,
        "single_runs_per_s": runs / single_s,
        "lockstep_runs_per_s": runs / lockstep_s,
        "speedup": single_s / lockstep_s,
        "single_s": single_s,
        "lockstep_s": lockstep_s,
        "max_relative_difference": difference,
    }


def _relative_difference(a: dict, b: dict) -> float:
    """Largest |x - y| / |x| over the numbers of two rollouts.json contents (wall time left out); inf when
    their structure or a non-number differs."""
    xs, ys = (_numbers({k: v for k, v in r.items() if k != "wall_time_s"}) for r in (a, b))
    if [k for k, _ in xs] != [k for k, _ in ys]:
        return float("inf")
    worst = 0.0
    for (_, x), (_, y) in zip(xs, ys, strict=True):
        if isinstance(x, float) and isinstance(y, float):
            worst = max(worst, abs(x - y) / abs(x) if x else abs(y))
        elif x != y:
            return float("inf")
    return worst


def _numbers(obj, path: str = "") -> list[tuple[str, object]]:
    if isinstance(obj, dict):
        return [item for k, v in obj.items() for item in _numbers(v, f"{path}/{k}")]
    if isinstance(obj, list):
        return [item for i, v in enumerate(obj) for item in _numbers(v, f"{path}/{i}")]
    return [(path, json.dumps(obj) if not isinstance(obj, int | float) or isinstance(obj, bool) else obj)]
