"""Finding a sweep's runs (results.json, rollouts.json), every job that started but left none, what was expected."""

from __future__ import annotations

import dataclasses
import json
import pathlib

from omegaconf import OmegaConf

from pgnn.errors import ConfigError
from pgnn.reporting.expected import expected_in
from pgnn.reporting.section_key import EXACT_PRIOR, NO_EXCITATION, NO_REGIME, PAPER_PROTOCOL, SectionKey
from pgnn.results import check_results
from pgnn.run_dir import RunDir, find_job_dirs, find_run_dirs

PAPER_PENALTY = "hinge"  # relu(-uᵀJ_c q̈), paper Eq. 10
# Models with MuJoCo's contact-free rigid-body dynamics as a prior (``model.prior.error`` applies to them);
# rigid_body had one before results.json recorded ``prior_error`` (then always MuJoCo's own model).
PRIOR_MODELS = ("rigid_body", "residual", "contact_force")


@dataclasses.dataclass(frozen=True)
class Run:
    """One finished job: its directory, its results.json and its rollouts.json (None without a usable one)."""

    path: pathlib.Path
    results: dict
    rollouts: dict | None = None
    # a run without a prior shown in the sections of a prior error its own results do not name (see
    # :func:`prior_free_views`); None: the run as recorded
    shared_prior_error: float | None = None

    @property
    def scenario(self) -> str:
        """The scenario, with what sets its data apart from the scenario's default named.

        ``data.train_trajectories`` and a fold other than 0 are part of it (``incline (5 trajectories)``,
        ``flat (fold 2)``): such runs learn from other data, so they are never averaged with the default.
        """
        qualifiers = []
        if self.train_trajectories is not None:
            qualifiers.append(f"{self.train_trajectories} trajectories")
        if self.fold != 0:
            qualifiers.append(f"fold {self.fold}")
        base = self.results["scenario"]
        return f"{base} ({', '.join(qualifiers)})" if qualifiers else base

    @property
    def base_scenario(self) -> str:
        """``results.json``'s scenario (a cell's, for a run with ``cells``), without :attr:`scenario`'s qualifiers."""
        return self.results["scenario"]

    @property
    def train_trajectories(self) -> int | None:
        """``data.train_trajectories`` (per trained-on env); None: all non-test trajectories."""
        value = self.results.get("train_trajectories")
        return None if value is None else int(value)

    @property
    def fold(self) -> int:
        """``data.split_seed``, the trajectory split: 0 is the default one (also before the split was recorded)."""
        return int(self.results.get("split_seed") or 0)

    @property
    def protocol(self) -> str:
        return self.results.get("protocol") or PAPER_PROTOCOL

    @property
    def regime(self) -> str:
        """The contact regime of the run's data (``regime=``; ``—`` before regimes)."""
        return self.results.get("regime", NO_REGIME)

    @property
    def excitation(self) -> str:
        """``excitation=`` of the run's data (``none`` before excitation was recorded)."""
        return self.results.get("excitation") or NO_EXCITATION

    @property
    def prior_error(self) -> float | None:
        """``model.prior.error`` of the run's rigid-body prior, as results.json records it (None: not recorded,
        or a model without a prior)."""
        value = self.results.get("prior_error")
        return None if value is None else float(value)

    @property
    def has_prior(self) -> bool:
        """Whether the model has a rigid-body prior (a recorded ``prior_error``, or one of :data:`PRIOR_MODELS`)."""
        return self.prior_error is not None or self.results["model"] in PRIOR_MODELS

    @property
    def key(self) -> SectionKey:
        """The run's regime, protocol, excitation and prior error: the report's sections are per key, so runs that
        learned from other data, trained by another rule or rest on another prior are never averaged together.

        A prior error not recorded is MuJoCo's own model (:data:`EXACT_PRIOR`); a run without a prior is in the
        exact prior's sections, and as :attr:`shared_prior_error` in those of every other error (``prior_free_views``).
        """
        prior = self.shared_prior_error if self.shared_prior_error is not None else self.prior_error
        return SectionKey(self.regime, self.protocol, self.excitation, EXACT_PRIOR if prior is None else prior)

    @property
    def model(self) -> str:
        """``model=`` (``ffnn``, a baseline, ...), or ``pgnn`` with its penalty variant named (not the paper's hinge).

        A results.json without a ``penalty`` block (a baseline that trains no network) has no penalty.
        """
        penalty = self.results.get("penalty") or {}
        if not penalty.get("used"):
            return self.results["model"]
        variant = [f"{penalty['kind']} penalty"] if penalty.get("kind", PAPER_PENALTY) != PAPER_PENALTY else []
        variant += ["second-order"] if penalty.get("second_order") else []
        return f"{self.results['model']} ({', '.join(variant)})" if variant else self.results["model"]

    @property
    def seed(self) -> int | None:
        return self.results["seed"]

    @property
    def schedule(self) -> str:
        """The λ schedule and its parameters, e.g. ``constant(value=50.0)``; ``-`` without a penalty."""
        if not (self.results.get("penalty") or {}).get("used"):
            return "-"
        params = {
            k: float(v) if isinstance(v, int | float) and not isinstance(v, bool) else v
            for k, v in self.results["lambda_schedule"].items()
            if k not in ("name", "_target_")
        }
        inner = ", ".join(f"{k}={v}" for k, v in sorted(params.items()))
        return f"{self.results['lambda_schedule']['name']}({inner})"


@dataclasses.dataclass(frozen=True)
class Unfinished:
    """A job that started but has no (usable) results.json: killed, failed or still running."""

    path: pathlib.Path
    scenario: str | None
    model: str | None
    seed: int | None
    regime: str = NO_REGIME
    excitation: str = NO_EXCITATION
    prior_error: float = EXACT_PRIOR

    @property
    def key(self) -> SectionKey:
        """The job's section key. Its protocol is not read from its config: it is held to the paper protocol's
        tables (a job of another protocol counts as a missing seed of the paper protocol's)."""
        return SectionKey(self.regime, excitation=self.excitation, prior_error=self.prior_error)

    @classmethod
    def from_job_dir(cls, job: RunDir) -> Unfinished:
        cfg = job.read_config()
        return cls(
            path=job.path,
            scenario=OmegaConf.select(cfg, "scenario.name"),
            model=OmegaConf.select(cfg, "model.name"),
            seed=OmegaConf.select(cfg, "seed"),
            regime=OmegaConf.select(cfg, "regime.regime", default=NO_REGIME),
            excitation=OmegaConf.select(cfg, "excitation.name", default=None) or NO_EXCITATION,
            prior_error=float(OmegaConf.select(cfg, "model.prior.error", default=None) or EXACT_PRIOR),
        )


@dataclasses.dataclass(frozen=True)
class Skipped:
    """A results.json that could not be used, and why."""

    path: pathlib.Path
    reason: str

    def __str__(self) -> str:
        return f"{self.path}: {self.reason}"


@dataclasses.dataclass(frozen=True)
class Repeat:
    """A run with the setting and seed of one already kept (``kept``), left out of the means."""

    path: pathlib.Path
    kept: pathlib.Path
    agreement: str  # "same test MSE", or both values

    def __str__(self) -> str:
        return f"`{self.path}` repeats `{self.kept}` ({self.agreement})"


@dataclasses.dataclass(frozen=True)
class Sweep:
    """What a set of directories holds: finished runs, jobs without a result, and expected job counts."""

    runs: list[Run]
    unfinished: list[Unfinished]  # jobs that started (they have a .hydra config) but left no results.json
    expected_jobs: int | None  # from the sweeps' multirun.yaml, when every directory has one
    skipped: list[Skipped]  # results.json files that could not be used, with the reason
    repeats: list[Repeat] = dataclasses.field(default_factory=list)  # same setting and seed again: counted once
    stale_rollouts: list[Skipped] = dataclasses.field(default_factory=list)  # rollouts.json not of this result

    @property
    def finished_jobs(self) -> int:
        """Jobs with a usable result: a run scored as several cells (``cell_views``) is one job."""
        return len({r.path for r in self.runs} | {r.path for r in self.repeats})


def collect(directories: list[pathlib.Path]) -> Sweep:
    """Read every results.json under ``directories``.

    Raises:
        ConfigError: a directory does not exist or holds no results.json at all.
    """
    runs, unfinished, skipped, stale = [], [], [], []
    expected: list[int | None] = []
    for root in directories:
        if not root.is_dir():
            raise ConfigError(f"report directory {str(root)!r} does not exist")
        for run_dir in find_run_dirs(root):
            try:
                results = json.loads(run_dir.results_file.read_text())
                check_results(results)
            except (ValueError, KeyError, TypeError) as err:
                skipped.append(Skipped(run_dir.results_file, str(err)))
                continue
            rollouts, problem = run_dir.read_rollouts(results)
            if problem is not None:
                stale.append(Skipped(run_dir.rollouts_file, problem))
            views, problem = cell_views(Run(path=run_dir.path, results=results, rollouts=rollouts))
            if problem is not None:
                skipped.append(Skipped(run_dir.results_file, problem))
            runs += views
        finished = {r.path for r in runs}
        unfinished += [Unfinished.from_job_dir(job) for job in find_job_dirs(root) if job.path not in finished]
        expected += [expected_in(m) for m in sorted(root.rglob("multirun.yaml"))] or [None]
    if skipped and not runs:
        raise ConfigError("no usable results.json: " + "; ".join(map(str, skipped)))
    if not runs and not unfinished:
        raise ConfigError(
            f"no results.json under {', '.join(map(str, directories))}: give sweep or run directories "
            "written by python -m pgnn.train"
        )
    total = None if any(e is None for e in expected) else sum(expected)
    unique, repeats = _drop_repeats(runs)
    unique += baselines_for_every_protocol(unique)
    unique += prior_free_views(unique)
    return Sweep(
        runs=unique, unfinished=unfinished, expected_jobs=total, skipped=skipped, repeats=repeats, stale_rollouts=stale
    )


def cell_views(run: Run) -> tuple[list[Run], str | None]:
    """The run as the report's scenarios see it: itself, or one view per entry of its ``cells``.

    A run whose scenario names ``cells`` (``conf/scenario/flat_and_transfer.yaml``: ``flat: [flat_horizontal]``,
    ``flat_to_incline: [incline_horizontal]``) was tested on several environments in one go; each view is that
    run scored as the named scenario on that environment alone: its ``test`` block (and its rollouts' mean)
    is the environment's own (``per_env``), ``test_envs`` is that environment and ``trained_as`` names the
    scenario that trained it. The training is the same for every view: one run gives several cells.

    Returns:
        (views, None), or ([], why) when a named environment has no scores in the run.
    """
    cells = run.results.get("cells")
    if not cells:
        return [run], None
    views = []
    for scenario, envs in cells.items():
        env = envs if isinstance(envs, str) else (envs[0] if len(envs) == 1 else None)
        if env is None:  # the per-env blocks of several envs cannot be pooled again from their means
            return [], f"cells names {scenario!r} -> {envs!r}: a cell is scored on one test env"
        scores = (run.results["test"].get("per_env") or {}).get(env)
        if not isinstance(scores, dict):
            return [], f"cells names {scenario!r} -> {env!r}, which the run was not tested on"
        results = {
            **run.results,
            "scenario": scenario,
            "trained_as": run.results["scenario"],
            "test_envs": [env],
            # the data this view learned from and was tested on (as a run of that scenario alone records them)
            "dataset_hashes": {
                name: h
                for name, h in (run.results.get("dataset_hashes") or {}).items()
                if name in [*run.results.get("train_envs", []), env]
            },
            "test": {**scores, "per_env": {env: scores}},
            "cells": None,
        }
        rollouts = None
        if run.rollouts is not None and env in (run.rollouts.get("per_env") or {}):
            own = run.rollouts["per_env"][env]
            rollouts = {
                **run.rollouts,
                "mean": own["mean"],
                "n_trajectories": len(own.get("trajectories") or []),
                "per_env": {env: own},
            }
        views.append(Run(path=run.path, results=results, rollouts=rollouts))
    return views, None


def baselines_for_every_protocol(runs: list[Run]) -> list[Run]:
    """A baseline run (``model.baseline``: trains nothing) once more for every other protocol trained in its regime.

    A protocol decides when training stops, so it does not touch a baseline: the same result belongs beside the
    networks of every protocol's tables (of the same regime, excitation and prior error). Returns the extra views
    (``protocol`` set to the other protocol).
    """
    protocols: dict[SectionKey, set[str]] = {}
    for run in runs:
        if not run.results.get("baseline"):
            protocols.setdefault(dataclasses.replace(run.key, protocol=PAPER_PROTOCOL), set()).add(run.protocol)
    views = []
    for run in runs:
        if run.results.get("baseline"):
            others = protocols.get(dataclasses.replace(run.key, protocol=PAPER_PROTOCOL), set()) - {run.protocol}
            for protocol in sorted(others):
                views.append(dataclasses.replace(run, results={**run.results, "protocol": protocol}))
    return views


def prior_free_views(runs: list[Run]) -> list[Run]:
    """A run without a rigid-body prior once more for every other prior error run beside it.

    ``model.prior.error`` perturbs the prior of the models that have one (:attr:`Run.has_prior`); FFNN, PGNN and
    the constant and linear baselines are the same run at every error, and belong beside the prior models of
    each error's tables (same regime, protocol and excitation). Only the full-data, fold-0 runs are shared (the
    main tables'). Returns the extra views (:attr:`Run.shared_prior_error` set to the other error).
    """
    errors: dict[SectionKey, set[float]] = {}
    for run in runs:
        if run.has_prior:
            errors.setdefault(dataclasses.replace(run.key, prior_error=EXACT_PRIOR), set()).add(run.key.prior_error)
    views = []
    for run in runs:
        if run.has_prior or run.train_trajectories is not None or run.fold != 0:
            continue
        for error in sorted(errors.get(run.key, set()) - {EXACT_PRIOR}):
            views.append(dataclasses.replace(run, shared_prior_error=error))
    return views


# What makes two runs the same experiment, with the λ schedule (not where they wrote, nor which sweep ran them).
_SETTING_KEYS = (
    "scenario",
    "regime",
    "protocol",
    "model",
    "penalty",
    "seed",
    "split_seed",
    "batch_size",
    "dataset_hashes",
    "holdout",
    "train_trajectories",
    "excitation",
    "prior_error",
)
# What a results.json written before a setting was recorded had: the same run as one that records the default.
_SETTING_DEFAULTS = {"holdout": "random", "protocol": PAPER_PROTOCOL, "regime": NO_REGIME, "excitation": NO_EXCITATION}


def _drop_repeats(runs: list[Run]) -> tuple[list[Run], list[Repeat]]:
    """One run per setting and seed (the first by path); a description of every repeat left out.

    Two sweeps given together can hold the same job (e.g. the λ ablation's constant λ = 50
    and Table 1's PGNN); a seed counted twice would weight the mean and shrink the spread.
    """
    first: dict[str, Run] = {}
    repeats = []
    for run in sorted(runs, key=lambda r: str(r.path)):
        setting = {k: run.results.get(k, _SETTING_DEFAULTS.get(k)) for k in _SETTING_KEYS}
        key = json.dumps({**setting, "schedule": run.schedule}, sort_keys=True, default=str)  # λ 50 == 50.0
        if key not in first:
            first[key] = run
            continue
        kept = first[key]
        a, b = kept.results["test"]["mse"], run.results["test"]["mse"]
        agreement = "same test MSE" if a == b else f"test MSE {b:.6g} here, {a:.6g} there"
        repeats.append(Repeat(run.path, kept.path, agreement))
    return list(first.values()), repeats
