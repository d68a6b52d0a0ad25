"""results.csv: one row per finished run, every test metric and rollout mean beside what sets the run apart."""

from __future__ import annotations

import csv
import io
import pathlib

from pgnn.reporting.collect import Sweep
from pgnn.reporting.paths import path_labeller
from pgnn.reporting.tables import ROLLOUT_METRICS, rollout_value

CSV_COLUMNS = (
    "scenario",
    "regime",
    "model",
    "schedule",
    "seed",
    "protocol",
    "trained_as",  # the scenario that trained it, for a run scored as one of its scenario's cells
    "train_trajectories",
    "split_seed",
    "excitation",  # the data's excitation (none: also a run that predates it)
    "prior_error",  # model.prior.error of the run's rigid-body prior, as recorded (empty: no prior, or not recorded)
    "nmse_pooled",
    "tip_acc_rms",
    "tip_acc_normal_rms",
    "tau_jacobian_error",
    "tau_jacobian_error_contact",
    "off_path_nmse",
    "nmse",
    "mse_phys",
    "mse",
    "mse_pooled",
    "mse_contact",
    "mse_free",
    "violation_rate",
    "violation_mean",
    "violation_rate_true",
    "violation_mean_true",
    "epochs_run",
    "best_epoch",
    "wall_time_s",
    "throughput_samples_per_s",
    "group_members",
    *(f"rollout_{key.replace('.', '_')}" for key in ROLLOUT_METRICS),  # rollouts.json means (pgnn.rollouts)
    "rollout_trajectories",
    "path",
)


def results_csv(sweep: Sweep, sources: list[pathlib.Path] | None = None) -> str:
    """One row per finished run; ``path`` relative to the sources' common parent when ``sources`` are given.

    Rows in the report's order (section key, scenario, model, schedule, seed); ``regime`` holds the contact
    regime alone, ``protocol`` the protocol. A run without a prior shown again in a prior error's sections
    (``Run.shared_prior_error``) is one row, its own. A test metric a run did not record is empty.
    """
    label = path_labeller(sources) if sources else str
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=CSV_COLUMNS)
    writer.writeheader()
    own = [r for r in sweep.runs if r.shared_prior_error is None]
    for run in sorted(own, key=lambda r: (r.key, r.scenario, r.model, r.schedule, str(r.seed))):
        test = run.results["test"]
        writer.writerow(
            {
                "scenario": run.scenario,
                "regime": run.regime,
                "model": run.model,
                "schedule": run.schedule,
                "seed": run.seed,
                "protocol": run.protocol,
                "trained_as": run.results.get("trained_as") or run.base_scenario,
                "train_trajectories": run.train_trajectories,
                "split_seed": run.results.get("split_seed"),
                "excitation": run.excitation,
                "prior_error": run.prior_error,
                **{k: test.get(k) for k in CSV_COLUMNS if k in test},
                **{
                    k: run.results.get(k)
                    for k in ("epochs_run", "best_epoch", "wall_time_s", "throughput_samples_per_s")
                },
                "group_members": (run.results.get("group") or {}).get("members"),
                **{f"rollout_{key.replace('.', '_')}": rollout_value(run, key) for key in ROLLOUT_METRICS},
                "rollout_trajectories": (run.rollouts or {}).get("n_trajectories"),
                "path": label(run.path),
            }
        )
    return out.getvalue()
