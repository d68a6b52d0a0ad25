"""Closed-loop rollouts of trained runs: ``python -m pgnn.rollouts <run or sweep dir> [...] [--trajectories N]``.

Every run directory under the given directories (``results.json`` with status ok and
``.hydra/config.yaml``, as ``python -m pgnn.train`` leaves them) is rolled out in the data
generation's computed-torque controller on its test trajectories (``pgnn.sim.evaluation``), with
the run's own config: the data module it was tested with (same datasets, same test
trajectories) and its model (the checkpoint of a network; a baseline refitted as it was scored).
The scores go to ``<run dir>/rollouts.json``; a run whose rollouts.json already holds the same
checkpoint, config and settings is skipped. ``--workers N`` evaluates N runs at once, in spawned
processes of one torch thread each. ``python -m pgnn.report`` shows the scores as its
"Closed-loop rollouts" table.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import math
import multiprocessing
import os
import pathlib
import sys
import time
from collections.abc import Sequence
from typing import Any

import torch
from omegaconf import DictConfig

from pgnn.data.datamodule import ContactDataModule
from pgnn.data.dataset import config_hash
from pgnn.errors import ConfigError
from pgnn.modules.dynamics_module import DynamicsModule
from pgnn.modules.predictors import baseline_predict, network_predictor
from pgnn.reporting.collect import Run
from pgnn.results import ROLLOUTS_FORMAT_VERSION
from pgnn.run_dir import CONFIG_FILE, RunDir, find_run_dirs
from pgnn.sim import build_scene
from pgnn.sim.evaluation import evaluate_model
from pgnn.sim.harness import OPEN_LOOP_HORIZONS, OPEN_LOOP_STRIDE, Predict
from pgnn.sim.scores import DIVERGENCE_THRESHOLD, MEAN_KEYS
from pgnn.training import build_datamodule
from pgnn.training.build import model_prior


def settings(trajectories: int | None = None) -> dict[str, Any]:
    """The rollout settings recorded in rollouts.json (a run is evaluated again when they change).

    Args:
        trajectories: Test trajectories per test env (the first N), or None for all.
    """
    return {
        "horizons": list(OPEN_LOOP_HORIZONS),
        "stride": OPEN_LOOP_STRIDE,
        "threshold_m": DIVERGENCE_THRESHOLD,
        "trajectories": trajectories,
    }


def find_runs(directories: Sequence[pathlib.Path]) -> tuple[list[pathlib.Path], list[str]]:
    """The run directories under ``directories`` (each one a run or a sweep), sorted, and why others are not runs.

    Raises:
        ConfigError: a directory does not exist or holds no finished run.
    """
    runs: list[pathlib.Path] = []
    notes: list[str] = []
    for root in directories:
        if not root.is_dir():
            raise ConfigError(f"directory {str(root)!r} does not exist")
        found = []
        for run in find_run_dirs(root):
            results = run.read_results()
            status = results.get("status") if results is not None else "unreadable"
            if status != "ok":
                notes.append(f"{run.path}: results.json has status {status!r}, not a finished run")
            elif not run.has_config():
                notes.append(f"{run.path}: no {CONFIG_FILE} (not written by python -m pgnn.train)")
            else:
                found.append(run.path)
        if not found:
            raise ConfigError(
                f"no finished run under {str(root)!r}: a run directory holds results.json with status ok and "
                f"{CONFIG_FILE}, as python -m pgnn.train writes them"
            )
        runs += [r for r in found if r not in runs]
    return runs, notes


def evaluate_run(run_dir: pathlib.Path, *, trajectories: int | None = None) -> dict:
    """Roll the run's model out on its test trajectories and write ``<run dir>/rollouts.json``.

    Args:
        run_dir: A run directory (``find_runs``).
        trajectories: The first N test trajectories of each test env; None: all of them.

    Returns:
        The rollouts.json content.

    Raises:
        ConfigError: a missing checkpoint, an unknown baseline, data that are not the run's (another
            dataset hash, or samples this env config does not reproduce).
    """
    started = time.perf_counter()
    run = RunDir(run_dir)
    results = run.read_results()
    checkpoint = run.checkpoint_file(results)
    baseline = results.get("baseline")
    if checkpoint is None and not baseline:
        raise ConfigError(f"run {run_dir}: results.json names neither a checkpoint nor a baseline")
    network = DynamicsModule.load(str(checkpoint)) if checkpoint is not None else None
    cfg = run.load_config()
    datamodule = _run_datamodule(run, cfg, results)
    per_env = {}
    for env in cfg.scenario.test:
        if network is not None:
            predict = network_predictor(network, build_scene(datamodule.envs[env]))
        else:
            predict = baseline_predict(str(baseline), datamodule, env=env, prior=model_prior(cfg))
        per_env[env] = _roll_out_env(datamodule, env, predict, trajectories)
    rollouts = {
        "format_version": ROLLOUTS_FORMAT_VERSION,
        "checkpoint": results.get("checkpoint") or "",
        "config_hash": results.get("config_hash"),
        "model": results.get("model"),
        "baseline": baseline,
        "dataset_hashes": datamodule.hashes,
        "settings": settings(trajectories),
        "n_trajectories": sum(len(r["trajectories"]) for r in per_env.values()),
        "mean": pooled_mean(per_env),
        "per_env": per_env,
        "wall_time_s": time.perf_counter() - started,
    }
    run.write_rollouts(rollouts)
    return rollouts


def _run_datamodule(run: RunDir, cfg: DictConfig, results: dict) -> ContactDataModule:
    """The data module the run was tested with, set up; ConfigError when this pgnn makes other datasets of it."""
    datamodule = build_datamodule(cfg)
    expected = results.get("dataset_hashes") or {}
    now = {name: config_hash(datamodule.envs[name]) for name in datamodule.env_names}
    if expected and now != expected:  # before loading: a dataset that is not the run's is not generated
        raise ConfigError(
            f"run {run.path}: it was trained and tested on the datasets {expected}; this pgnn makes {now} of its "
            "config (the data format, MuJoCo or Menagerie changed since): re-run the job to roll it out"
        )
    datamodule.setup("fit")
    return datamodule


def _roll_out_env(datamodule: ContactDataModule, env: str, predict: Predict, trajectories: int | None) -> dict:
    """``evaluate_model`` of ``predict`` on env's test trajectories (the first ``trajectories``; None: all)."""
    env_cfg = datamodule.envs[env]
    scene = build_scene(env_cfg)
    test = [int(i) for i in datamodule.splits[env].test]
    return evaluate_model(
        predict=predict,
        env_cfg=env_cfg,
        arrays=datamodule.datasets[env].arrays,
        trajectories=test if trajectories is None else test[:trajectories],
        scene=scene,
        horizons=OPEN_LOOP_HORIZONS,
        stride=OPEN_LOOP_STRIDE,
        threshold=DIVERGENCE_THRESHOLD,
    )


def pooled_mean(per_env: dict[str, dict]) -> dict:
    """Means over every trajectory of every env (``evaluate_model``'s ``mean``, pooled across envs).

    Each metric is averaged over the trajectories where it is defined (tracking over those that did
    not blow up, time to divergence over those that diverged); None where it is nowhere defined.
    """
    trajs = [m for report in per_env.values() for m in report["trajectories"]]

    def mean(values: list) -> float | None:
        defined = [float(v) for v in values if v is not None and math.isfinite(v)]
        return sum(defined) / len(defined) if defined else None

    out: dict[str, Any] = {k: mean([m[k] for m in trajs]) for k in MEAN_KEYS}
    out["diverged_fraction"] = mean([float(m["diverged"]) for m in trajs])
    out["blew_up_fraction"] = mean([float(m["blew_up"]) for m in trajs])
    horizons = trajs[0]["open_loop_q_rms_rad"] if trajs else {}
    out["open_loop_q_rms_rad"] = {n: mean([m["open_loop_q_rms_rad"][n] for m in trajs]) for n in horizons}
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m pgnn.rollouts",
        description="Roll trained runs out in the computed-torque controller; write <run dir>/rollouts.json.",
    )
    parser.add_argument("directories", nargs="+", type=pathlib.Path, help="run or sweep directories")
    parser.add_argument(
        "--trajectories", type=int, default=None, metavar="N", help="the first N test trajectories of each test env"
    )
    parser.add_argument("--workers", type=int, default=1, metavar="N", help="runs evaluated at once, in N processes")
    args = parser.parse_args(argv)
    try:
        for name, value in (("--trajectories", args.trajectories), ("--workers", args.workers)):
            if value is not None and value < 1:
                raise ConfigError(f"{name} {value} is invalid: give an integer >= 1")
        runs, notes = find_runs(args.directories)
        wanted = settings(args.trajectories)
        todo, rows = [], {}
        for run_dir in runs:
            run = RunDir(run_dir)
            results = run.read_results()
            run.checkpoint_file(results)  # a missing checkpoint stops here, before any long work
            if run.rollouts_up_to_date(results, wanted):
                rows[run_dir] = _row(run_dir, results, run.read_rollouts(results)[0], "up to date")
            else:
                todo.append(run_dir)
                rows[run_dir] = None
    except ConfigError as err:
        _fail(err)
    for note in notes:
        print(f"skipping {note}")
    failures = []
    for i, (run_dir, outcome) in enumerate(_evaluate_all(todo, args.trajectories, args.workers), 1):
        results = RunDir(run_dir).read_results()
        if isinstance(outcome, ConfigError):
            failures.append(f"error: {outcome}")
            print(failures[-1], file=sys.stderr)
            rows[run_dir] = _row(run_dir, results, None, "error")
            continue
        print(
            f"[{i}/{len(todo)}] {_shown(run_dir)}: {outcome['n_trajectories']} test "
            f"trajector{'y' if outcome['n_trajectories'] == 1 else 'ies'} rolled out in {outcome['wall_time_s']:.1f} s"
        )
        rows[run_dir] = _row(run_dir, results, outcome, "evaluated")
    _print_table([r for r in rows.values() if r is not None])
    evaluated = sum(r is not None and r["status"] == "evaluated" for r in rows.values())
    up_to_date = sum(r is not None and r["status"] == "up to date" for r in rows.values())
    print(f"{evaluated} runs evaluated, {up_to_date} up to date (skipped), {len(failures)} failed")
    if failures:
        sys.exit(2)


def _evaluate_all(todo: list[pathlib.Path], trajectories: int | None, workers: int):
    """(run dir, rollouts dict or the ConfigError that stopped it), in the order they finish."""
    if workers == 1 or len(todo) <= 1:
        if todo:
            _one_thread()
        for run_dir in todo:
            yield run_dir, _evaluate_or_error(run_dir, trajectories)
        return
    # spawn, not fork: this process may hold torch or MuJoCo state that forking would copy
    with concurrent.futures.ProcessPoolExecutor(
        max_workers=min(workers, len(todo)), mp_context=multiprocessing.get_context("spawn"), initializer=_one_thread
    ) as pool:
        futures = {pool.submit(_evaluate_or_error, run_dir, trajectories): run_dir for run_dir in todo}
        for future in concurrent.futures.as_completed(futures):
            yield futures[future], future.result()


def _one_thread() -> None:
    torch.set_num_threads(1)  # B is at most a few hundred rows: one thread per process is fastest


def _evaluate_or_error(run_dir: pathlib.Path, trajectories: int | None) -> dict | ConfigError:
    try:
        return evaluate_run(run_dir, trajectories=trajectories)
    except ConfigError as err:
        return err


def _row(run_dir: pathlib.Path, results: dict, rollouts: dict | None, status: str) -> dict:
    mean = (rollouts or {}).get("mean") or {}
    return {
        "run": _shown(run_dir),
        "model": Run(path=run_dir, results=results).model,
        "tracking_rms_mm": mean.get("tracking_rms_mm"),
        "penetration_max_mm": mean.get("penetration_max_mm"),
        "diverged_fraction": mean.get("diverged_fraction"),
        "status": status,
    }


def _shown(path: pathlib.Path) -> str:
    relative = os.path.relpath(path.resolve())
    return str(path) if relative.startswith("..") else relative


def _print_table(rows: list[dict]) -> None:
    header = ("run", "model", "tracking RMS (mm)", "max penetration (mm)", "diverged fraction", "status")
    lines = [
        (
            r["run"],
            r["model"],
            _number(r["tracking_rms_mm"]),
            _number(r["penetration_max_mm"]),
            _number(r["diverged_fraction"]),
            r["status"],
        )
        for r in rows
    ]
    widths = [max(len(line[i]) for line in [header, *lines]) for i in range(len(header))]
    for line in [header, *lines]:
        cells = [c.rjust(w) if 2 <= i < 5 else c.ljust(w) for i, (c, w) in enumerate(zip(line, widths, strict=True))]
        print("  ".join(cells).rstrip())


def _number(value: float | None) -> str:
    return "—" if value is None else f"{value:.3g}"


def _fail(err: Exception) -> None:
    print(f"error: {err}", file=sys.stderr)
    sys.exit(2)


if __name__ == "__main__":
    main()
