"""Closed-loop rollouts of trained runs: ``python -m pgnn.rollouts <run or sweep dir> [...] [--trajectories N]``.

Every run directory under the given directories (``results.json`` with status ok and
``.hydra/config.yaml``, as ``python -m pgnn.train`` leaves them) is rolled out in the data
generation's computed-torque controller on its test trajectories (``pgnn.sim.closed_loop``), with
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
import json
import math
import multiprocessing
import os
import pathlib
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from pgnn.atomic import write_json_atomic
from pgnn.data.dataset import config_hash
from pgnn.errors import CheckpointError, ConfigError
from pgnn.modules.baselines import baseline_predictor
from pgnn.modules.dynamics_module import DynamicsModule
from pgnn.reporting.collect import RESULTS_FILE, ROLLOUTS_FILE, ROLLOUTS_FORMAT_VERSION, Run
from pgnn.sim import build_scene
from pgnn.sim.evaluation import evaluate_model
from pgnn.sim.harness import OPEN_LOOP_HORIZONS, OPEN_LOOP_STRIDE, Predict
from pgnn.sim.scores import DIVERGENCE_THRESHOLD, MEAN_KEYS
from pgnn.train import build_datamodule

HYDRA_CONFIG = pathlib.Path(".hydra") / "config.yaml"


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
        for path in sorted(root.rglob(RESULTS_FILE)):
            try:
                status = json.loads(path.read_text()).get("status")
            except (OSError, ValueError, AttributeError):
                status = "unreadable"
            if status != "ok":
                notes.append(f"{path.parent}: results.json has status {status!r}, not a finished run")
            elif not (path.parent / HYDRA_CONFIG).is_file():
                notes.append(f"{path.parent}: no {HYDRA_CONFIG} (not written by python -m pgnn.train)")
            else:
                found.append(path.parent)
        if not found:
            raise ConfigError(
                f"no finished run under {str(root)!r}: a run directory holds results.json with status ok and "
                f"{HYDRA_CONFIG}, as python -m pgnn.train writes them"
            )
        runs += [r for r in found if r not in runs]
    return runs, notes


def checkpoint_path(run_dir: pathlib.Path, results: dict) -> pathlib.Path | None:
    """The run's checkpoint file (None for a baseline): ``<run dir>/checkpoints/<name>``, else where results.json says.

    The run directory's own copy first: results.json holds the absolute path the checkpoint was written to,
    which a sweep directory moved or copied after training no longer has; a resumed run's checkpoints stay
    in the directory it resumed from, which the path names.

    Raises:
        CheckpointError: a network run whose checkpoint is in neither place.
    """
    named = results.get("checkpoint") or ""
    if not named:
        return None
    for candidate in (run_dir / "checkpoints" / pathlib.Path(named).name, pathlib.Path(named)):
        if candidate.is_file():
            return candidate
    raise CheckpointError(
        f"run {run_dir}: its checkpoint {named!r} (results.json) does not exist, nor does "
        f"{run_dir / 'checkpoints' / pathlib.Path(named).name}; re-run the job or restore the file"
    )


def is_up_to_date(run_dir: pathlib.Path, results: dict, wanted: dict) -> bool:
    """Whether ``<run dir>/rollouts.json`` holds rollouts of this checkpoint and config with these settings."""
    try:
        existing = json.loads((run_dir / ROLLOUTS_FILE).read_text())
    except (OSError, ValueError):
        return False
    return (
        isinstance(existing, dict)
        and existing.get("format_version") == ROLLOUTS_FORMAT_VERSION
        and existing.get("checkpoint") == (results.get("checkpoint") or "")
        and existing.get("config_hash") == results.get("config_hash")
        and existing.get("settings") == wanted
    )


def load_run_config(run_dir: pathlib.Path) -> DictConfig:
    """The run's own config (``.hydra/config.yaml``), its dataset root made absolute as the run saw it.

    ``paths.data_dir`` relative to the directory training started in (Hydra's ``runtime.cwd``, in
    ``.hydra/hydra.yaml``), so the same datasets are found from any working directory.

    Raises:
        ConfigError: the config cannot be read.
    """
    try:
        cfg = OmegaConf.load(run_dir / HYDRA_CONFIG)
        data_dir = pathlib.Path(str(OmegaConf.select(cfg, "paths.data_dir", throw_on_missing=True)))
    except Exception as err:  # OmegaConf/YAML raise many types for a broken or foreign file
        raise ConfigError(f"run {run_dir}: {HYDRA_CONFIG} cannot be read ({type(err).__name__}: {err})") from err
    if not data_dir.is_absolute():
        hydra_yaml = run_dir / ".hydra" / "hydra.yaml"
        cwd = OmegaConf.select(OmegaConf.load(hydra_yaml), "hydra.runtime.cwd") if hydra_yaml.is_file() else None
        data_dir = pathlib.Path(cwd or os.getcwd()) / data_dir
    cfg.paths.data_dir = str(data_dir)
    return cfg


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
    results = json.loads((run_dir / RESULTS_FILE).read_text())
    checkpoint = checkpoint_path(run_dir, results)
    baseline = results.get("baseline")
    if checkpoint is None and not baseline:
        raise ConfigError(f"run {run_dir}: results.json names neither a checkpoint nor a baseline")
    network = DynamicsModule.load(str(checkpoint)) if checkpoint is not None else None

    cfg = load_run_config(run_dir)
    datamodule = build_datamodule(cfg)
    expected = results.get("dataset_hashes") or {}
    now = {name: config_hash(datamodule.envs[name]) for name in datamodule.env_names}
    if expected and now != expected:  # before loading: a dataset that is not the run's is not generated
        raise ConfigError(
            f"run {run_dir}: it was trained and tested on the datasets {expected}; this pgnn makes {now} of its "
            "config (the data format, MuJoCo or Menagerie changed since): re-run the job to roll it out"
        )
    datamodule.setup("fit")
    per_env = {}
    for env in cfg.scenario.test:
        env_cfg = datamodule.envs[env]
        scene = build_scene(env_cfg)
        if network is not None:
            predict = _network_predictor(network)
        else:
            predict = _baseline_predictor(str(baseline), datamodule, env=env)
        test = [int(i) for i in datamodule.splits[env].test]
        per_env[env] = evaluate_model(
            predict=predict,
            env_cfg=env_cfg,
            arrays=datamodule.datasets[env].arrays,
            trajectories=test if trajectories is None else test[:trajectories],
            scene=scene,
            horizons=OPEN_LOOP_HORIZONS,
            stride=OPEN_LOOP_STRIDE,
            threshold=DIVERGENCE_THRESHOLD,
        )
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
    write_json_atomic(run_dir / ROLLOUTS_FILE, rollouts)
    return rollouts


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
            results = json.loads((run_dir / RESULTS_FILE).read_text())
            checkpoint_path(run_dir, results)  # a missing checkpoint stops here, before any long work
            if is_up_to_date(run_dir, results, wanted):
                rows[run_dir] = _row(run_dir, results, json.loads((run_dir / ROLLOUTS_FILE).read_text()), "up to date")
            else:
                todo.append(run_dir)
                rows[run_dir] = None
    except ConfigError as err:
        _fail(err)
    for note in notes:
        print(f"skipping {note}")
    failures = []
    for i, (run_dir, outcome) in enumerate(_evaluate_all(todo, args.trajectories, args.workers), 1):
        results = json.loads((run_dir / RESULTS_FILE).read_text())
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


def _network_predictor(network: DynamicsModule) -> Predict:
    """``DynamicsModule.predict`` on numpy float64 arrays (the network computes in float32).

    The contact geometry goes to a projected model only: the others do not read it.
    """
    projected = network.projection is not None

    def predict(
        q: np.ndarray,
        qd: np.ndarray,
        tau: np.ndarray,
        u: np.ndarray,
        phi: np.ndarray,
        *,
        jc: np.ndarray,
        minv_a: np.ndarray,
        jdot_qd: np.ndarray,
    ) -> np.ndarray:
        inputs = [_tensor(a) for a in (q, qd, tau, u, phi)]
        contact = {"jc": _tensor(jc), "minv_a": _tensor(minv_a), "jdot_qd": _tensor(jdot_qd)} if projected else {}
        return network.predict(*inputs, **contact).double().numpy()

    return predict


def _tensor(a: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))


def _baseline_predictor(name: str, datamodule, *, env: str) -> Predict:
    """``baseline_predictor`` as a ``Predict``: a baseline reads none of the contact geometry."""
    baseline = baseline_predictor(name, datamodule, env=env)

    def predict(
        q: np.ndarray, qd: np.ndarray, tau: np.ndarray, u: np.ndarray, phi: np.ndarray, **contact: np.ndarray
    ) -> np.ndarray:
        return baseline(q, qd, tau, u, phi)

    return predict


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
