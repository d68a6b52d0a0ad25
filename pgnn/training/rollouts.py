"""Closed-loop rollouts of trained runs, one run alone (``evaluate_run``) or many in lockstep (``evaluate_runs``).

A run's rollouts are its model in the data generation's controller on its test trajectories
(``pgnn.sim.evaluation``), with the run's own config: the data module it was tested with (same
datasets, same test trajectories) and its model (the checkpoint of a network; a baseline refitted
as it was scored). ``evaluate_runs`` takes the runs one data module at a time and rolls out every run
of the same test set (env config, dataset hash and test trajectories) together (``pgnn.sim.lockstep``,
networks stacked by ``pgnn.modules.lockstep``): one model call per simulation step for all runs × trajectories, MuJoCo
per state as alone; the data module, scene and references are made once per test set. What it
writes is what ``evaluate_run`` writes for each run, but for the wall time (a run's share of its
groups') and float32 rounding of stacked networks (``pgnn.modules.lockstep``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import time
from collections.abc import Iterator, Sequence
from typing import Any

from omegaconf import DictConfig, OmegaConf

from pgnn.data.datamodule import ContactDataModule
from pgnn.data.dataset import config_hash
from pgnn.errors import ConfigError
from pgnn.modules.dynamics_module import DynamicsModule
from pgnn.modules.lockstep import lockstep_predictor
from pgnn.modules.predictors import baseline_predict
from pgnn.results import ROLLOUTS_FORMAT_VERSION
from pgnn.run_dir import RunDir
from pgnn.sim.evaluation import references_of
from pgnn.sim.harness import OPEN_LOOP_HORIZONS, OPEN_LOOP_STRIDE
from pgnn.sim.lockstep import evaluate_models
from pgnn.sim.scores import DIVERGENCE_THRESHOLD, MEAN_KEYS
from pgnn.training.build import build_datamodule, model_prior

# Run × trajectory rows rolled out in one lockstep at most. A row of a 10 s trajectory holds about 8 MB while it runs
# (its closed loop's states 1.9 MB, its MjData 0.75 MB, its open loop's torques and MuJoCo's q at 100 start points
# 1.1 MB, the scores' temporaries); a test set with more rows goes in parts of whole runs (rows never mix: the
# same numbers). 512 rows: about 4 GB a process; a part of one run is slower (fewer rows share each model call).
LOCKSTEP_ROWS = 512
_EVAL = {"horizons": OPEN_LOOP_HORIZONS, "stride": OPEN_LOOP_STRIDE, "threshold": DIVERGENCE_THRESHOLD}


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


@dataclasses.dataclass
class _Run:
    """A run loaded for rolling out: its results, config, data module and model."""

    path: pathlib.Path
    results: dict
    cfg: DictConfig
    datamodule: ContactDataModule
    network: DynamicsModule | None

    @property
    def baseline(self) -> str | None:
        return self.results.get("baseline")

    def test_set(self, env: str, trajectories: int | None) -> tuple[str, str, tuple[int, ...]]:
        """(env, its dataset hash, the test trajectories rolled out): what runs rolled out together share."""
        test = [int(i) for i in self.datamodule.splits[env].test]
        chosen = test if trajectories is None else test[:trajectories]
        return env, config_hash(self.datamodule.envs[env]), tuple(chosen)

    def model(self, env: str):
        """The network, or the baseline's ``Predict`` in env (``baseline_predict``)."""
        if self.network is not None:
            return self.network
        return baseline_predict(str(self.baseline), self.datamodule, env=env, prior=model_prior(self.cfg))


def _load(run_dir: pathlib.Path, datamodules: dict[str, ContactDataModule] | None = None) -> _Run:
    """The run's results, config, set-up data module (shared through ``datamodules``) and network, if any."""
    run = RunDir(run_dir)
    results = run.read_results()
    checkpoint = run.checkpoint_file(results)
    if checkpoint is None and not results.get("baseline"):
        raise ConfigError(f"run {run_dir}: results.json names neither a checkpoint nor a baseline")
    network = DynamicsModule.load(str(checkpoint)) if checkpoint is not None else None
    cfg = run.load_config()
    key = _datamodule_key(cfg)
    datamodule = (datamodules or {}).get(key) or _run_datamodule(run, cfg, results)
    expected = results.get("dataset_hashes") or {}
    if expected and datamodule.hashes != expected:  # a shared one was checked against another run's hashes
        datamodule = _run_datamodule(run, cfg, results)
    if datamodules is not None:
        datamodules[key] = datamodule
    return _Run(path=run_dir, results=results, cfg=cfg, datamodule=datamodule, network=network)


def _datamodule_key(cfg: DictConfig) -> str:
    """What the test set and a baseline's fit depend on: runs with equal keys share one data module."""
    parts = {k: OmegaConf.to_container(cfg[k], resolve=True) for k in ("scenario", "data")}
    parts |= {"data_dir": str(cfg.paths.data_dir), "prior": model_prior(cfg) if cfg.model.get("structure") else None}
    return json.dumps(parts, sort_keys=True, default=str)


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


def evaluate_run(run_dir: pathlib.Path, *, trajectories: int | None = None) -> dict:
    """Roll the run's model out alone on its test trajectories and write ``<run dir>/rollouts.json``.

    The lockstep of one run (``evaluate_runs``): what it writes is bitwise what the run gets rolled
    out with any others (``pgnn.modules.lockstep``).

    Args:
        run_dir: A run directory (``pgnn.rollouts.find_runs``).
        trajectories: The first N test trajectories of each test env; None: all of them.

    Returns:
        The rollouts.json content.

    Raises:
        ConfigError: a missing checkpoint, an unknown baseline, data that are not the run's (another
            dataset hash, or samples this env config does not reproduce).
    """
    [(_, outcome)] = list(evaluate_runs([run_dir], trajectories=trajectories))
    if isinstance(outcome, ConfigError):
        raise outcome
    return outcome


def _test_inputs(run: _Run, env: str, chosen: Sequence[int]) -> dict:
    return {"env_cfg": run.datamodule.envs[env], "arrays": run.datamodule.datasets[env].arrays, "trajectories": chosen}


def evaluate_runs(
    run_dirs: Sequence[pathlib.Path], *, trajectories: int | None = None
) -> Iterator[tuple[pathlib.Path, dict | ConfigError]]:
    """Roll every run out, those of one test set in lockstep; (run dir, rollouts.json content or its ConfigError).

    The runs are taken one data module at a time (the runs of one scenario, data and prior: ``_datamodule_key``),
    so only one is held (0.2-0.5 GB a scenario of the second edition: all of them at once filled this
    machine's 24 GB); runs of other data modules on the same test set go in a lockstep of their own (the
    same numbers: a row never depends on the rows beside it). Each run's ``rollouts.json`` is written as
    ``evaluate_run`` writes it; a run is yielded once every one of its test envs is done, its ``wall_time_s``
    its loading plus its share of each group's time.
    """
    for dirs in runs_by_datamodule(run_dirs):
        yield from evaluate_runs_of_one_datamodule(dirs, trajectories)


def runs_by_datamodule(run_dirs: Sequence[pathlib.Path]) -> list[list[pathlib.Path]]:
    """The runs in groups that share a data module (``_datamodule_key``), groups and runs in first-seen order.

    A run whose config cannot be read is a group of its own (``evaluate_runs`` reports its error in its turn).
    """
    by_datamodule: dict[str, list[pathlib.Path]] = {}
    for run_dir in run_dirs:
        try:
            key = _datamodule_key(RunDir(run_dir).load_config())
        except ConfigError:
            key = f"unreadable {run_dir}"
        by_datamodule.setdefault(key, []).append(run_dir)
    return list(by_datamodule.values())


def evaluate_runs_of_one_datamodule(
    run_dirs: Sequence[pathlib.Path], trajectories: int | None
) -> Iterator[tuple[pathlib.Path, dict | ConfigError]]:
    """``evaluate_runs`` of runs already grouped by ``runs_by_datamodule`` (a run whose data module is not the
    first's loads its own, ``_load``): what a ``pgnn.rollouts`` worker runs on its task, without grouping again."""
    datamodules: dict[str, ContactDataModule] = {}
    runs, groups, spent = [], {}, {}
    for run_dir in run_dirs:
        started = time.perf_counter()
        try:
            run = _load(run_dir, datamodules)
            keys = [run.test_set(env, trajectories) for env in run.cfg.scenario.test]
        except ConfigError as err:
            yield run_dir, err
            continue
        runs.append(run)
        spent[run_dir] = time.perf_counter() - started
        for key in keys:
            groups.setdefault(key, []).append(run)
    per_env: dict[pathlib.Path, dict] = {run.path: {} for run in runs}
    failed: dict[pathlib.Path, ConfigError] = {}
    done: set[pathlib.Path] = set()
    for (env, _, chosen), members in groups.items():
        started = time.perf_counter()
        try:
            reports = _evaluate_test_set(env, chosen, members)
        except ConfigError as err:
            reports = [err] * len(members)
        share = (time.perf_counter() - started) / len(members)
        for run, report in zip(members, reports, strict=True):
            spent[run.path] += share
            if isinstance(report, ConfigError):
                failed[run.path] = report
            else:
                per_env[run.path][env] = report
        for run in members:
            if run.path not in done and (run.path in failed or len(per_env[run.path]) == len(run.cfg.scenario.test)):
                done.add(run.path)
                yield (
                    run.path,
                    failed.get(run.path) or _write(run, _in_order(run, per_env), trajectories, spent[run.path]),
                )


def _in_order(run: _Run, per_env: dict[pathlib.Path, dict]) -> dict:
    return {env: per_env[run.path][env] for env in run.cfg.scenario.test}


def _evaluate_test_set(env: str, chosen: tuple[int, ...], members: list[_Run]) -> list[dict]:
    """``evaluate_model`` of every member's model on env's ``chosen`` test trajectories, in lockstep.

    The members go in parts of at most ``LOCKSTEP_ROWS`` run × trajectory rows (at least one run a part);
    the scene and MuJoCo's reference trajectories are made once for all parts.
    """
    first = members[0]
    scene = first.datamodule.scene(env)
    inputs = _test_inputs(first, env, chosen)
    references = references_of(scene=scene, **inputs)
    per_part = max(1, LOCKSTEP_ROWS // max(1, len(chosen)))
    reports = []
    for i in range(0, len(members), per_part):
        models = [run.model(env) for run in members[i : i + per_part]]
        predict = lockstep_predictor(models, scene)
        reports += evaluate_models(
            predict=predict, n_models=len(models), **inputs, scene=scene, references=references, **_EVAL
        )
    return reports


def _write(run: _Run, per_env: dict, trajectories: int | None, wall_time_s: float) -> dict:
    """The rollouts.json content of ``run``, written."""
    rollouts = {
        "format_version": ROLLOUTS_FORMAT_VERSION,
        "checkpoint": run.results.get("checkpoint") or "",
        "config_hash": run.results.get("config_hash"),
        "model": run.results.get("model"),
        "baseline": run.baseline,
        "dataset_hashes": run.datamodule.hashes,
        "settings": settings(trajectories),
        "n_trajectories": sum(len(r["trajectories"]) for r in per_env.values()),
        "mean": pooled_mean(per_env),
        "per_env": per_env,
        "wall_time_s": wall_time_s,
    }
    RunDir(run.path).write_rollouts(rollouts)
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
