"""REPORT.md and results.csv from collected runs.

Paths in both are relative to the sources' common parent directory (see :func:`path_labeller`),
so a report committed from one machine names no directory of that machine.
"""

from __future__ import annotations

import csv
import io
import os
import pathlib
from collections.abc import Callable

from pgnn.reporting import statistics as stats
from pgnn.reporting.collect import Sweep
from pgnn.reporting.figures import schedule_magnitude
from pgnn.reporting.tables import (
    ABLATION_COLUMNS,
    METRICS,
    OTHER_RUNS_COLUMNS,
    PAPER_TABLE1,
    PAPER_TABLE2,
    PAPER_TABLE_COLUMNS,
    SCENARIO_LABELS,
    TABLE1_SCENARIOS,
    TABLE2_SCENARIOS,
    Cell,
    Stat,
    ablated_scenarios,
    main_cell,
    paired_ratio,
)

CSV_COLUMNS = (
    "scenario",
    "regime",
    "model",
    "schedule",
    "seed",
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
    "path",
)


def results_csv(sweep: Sweep, sources: list[pathlib.Path] | None = None) -> str:
    """One row per finished run; ``path`` relative to the sources' common parent when ``sources`` are given."""
    label = path_labeller(sources) if sources else str
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=CSV_COLUMNS)
    writer.writeheader()
    for run in sorted(sweep.runs, key=lambda r: (r.regime, r.scenario, r.model, r.schedule, str(r.seed))):
        test = run.results["test"]
        writer.writerow(
            {
                "scenario": run.scenario,
                "regime": run.regime,
                "model": run.model,
                "schedule": run.schedule,
                "seed": run.seed,
                **{k: test.get(k) for k in CSV_COLUMNS if k in test},
                **{
                    k: run.results.get(k)
                    for k in ("epochs_run", "best_epoch", "wall_time_s", "throughput_samples_per_s")
                },
                "path": label(run.path),
            }
        )
    return out.getvalue()


def path_labeller(sources: list[pathlib.Path]) -> Callable[[pathlib.Path], str]:
    """A function that writes a path under ``sources`` relative to their common parent directory.

    The parent of the common directory when that is one of the sources (a single sweep shows
    as ``<sweep dir name>/...``), so every label starts with the name of a source. Paths are
    made absolute lexically (symbolic links are not resolved, as ``rglob`` found them).
    """
    absolute = [os.path.abspath(s) for s in sources]
    base = os.path.commonpath(absolute)
    if base in absolute:
        base = os.path.dirname(base)

    def label(path: pathlib.Path) -> str:
        relative = os.path.relpath(os.path.abspath(path), base)
        return pathlib.Path(relative).as_posix() if not relative.startswith("..") else pathlib.Path(path).name

    return label


def regimes_of(cells: list[Cell]) -> list[str]:
    """The contact regimes the cells were run in, sorted."""
    return sorted({c.regime for c in cells})


def report_markdown(sweep: Sweep, cells: list[Cell], sources: list[pathlib.Path], figures: list[str]) -> str:
    """The whole report: completeness, Table 1, Table 2 and the λ ablation (once per contact regime), figures."""
    regimes = regimes_of(cells)
    label = path_labeller(sources)
    lines = ["# pgnn report", "", "Sources: " + ", ".join(f"`{label(s)}`" for s in sources)]
    lines += ["(paths in this report are relative to the sources' common parent directory)", ""]
    lines += ["Contact regime: " + ", ".join(f"`{r}`" for r in regimes) + ' (`regime=`, README "Data").', ""]
    lines += _completeness(sweep, label)
    tables = [
        ("Table 1 — learning discontinuous dynamics", TABLE1_SCENARIOS, PAPER_TABLE1),
        ("Table 2 — generalising to a different contact normal", TABLE2_SCENARIOS, PAPER_TABLE2),
    ]
    for regime in regimes:  # runs of different regimes learn from different data: never one table
        in_regime = [c for c in cells if c.regime == regime]
        suffix = f" (regime `{regime}`)" if len(regimes) > 1 else ""
        for title, scenarios, paper in tables:
            if any(c.scenario in scenarios for c in in_regime):
                lines += _paper_table(title + suffix, scenarios, paper, sweep, in_regime, regime)
        lines += _ablation(in_regime, suffix)
    in_tables = set(TABLE1_SCENARIOS) | set(TABLE2_SCENARIOS)
    other = [c for c in cells if c.scenario not in in_tables or c.model not in ("ffnn", "pgnn")]
    if other:  # other scenarios, and penalty variants (second-order, squared hinge) beside the tables
        lines += ["## Other runs", "", *_cell_table(other), ""]
    if figures:
        lines += ["## Figures", "", *[f"![{f}]({f})" for f in figures], ""]
    return "\n".join(lines)


def _completeness(sweep: Sweep, label: Callable[[pathlib.Path], str]) -> list[str]:
    found = sweep.finished_jobs
    lines = ["## Completeness", ""]
    if sweep.expected_jobs is not None:
        status = "complete" if found >= sweep.expected_jobs and not sweep.unfinished else "**INCOMPLETE**"
        lines.append(f"{found} of {sweep.expected_jobs} expected jobs finished: {status}.")
    else:
        lines.append(f"{found} finished runs (no multirun.yaml to say how many were expected).")
    if sweep.unfinished:
        lines += ["", f"{len(sweep.unfinished)} jobs started but left no results.json (failed, killed or running):"]
        lines += [f"- `{label(u.path)}` ({u.scenario}, {u.model}, seed {u.seed})" for u in sweep.unfinished]
    if sweep.skipped:
        lines += ["", "Unusable results files:", *[f"- `{label(s.path)}`: {s.reason}" for s in sweep.skipped]]
    if sweep.repeats:
        lines += ["", f"{len(sweep.repeats)} runs repeat a setting and seed already found; each is counted once:"]
        lines += [f"- `{label(r.path)}` repeats `{label(r.kept)}` ({r.agreement})" for r in sweep.repeats]
    return [*lines, ""]


CELL_NOTE = (
    f"Each cell: mean over seeds [95 % CI of the mean: percentile bootstrap, {stats.N_RESAMPLES:,} resamples]; "
    "a single seed shows its value alone; (n = k) where a metric is missing for some of the row's seeds. "
    "With few seeds the bootstrap interval is narrow (with 3 it is the seeds' range)."
)


def _paper_table(title: str, scenarios, paper: dict, sweep: Sweep, cells: list[Cell], regime: str) -> list[str]:
    seeds_asked = _seeds_asked(sweep, scenarios, regime)
    runs = [r for r in sweep.runs if r.regime == regime]
    # every seed any row of this table ran: a row with fewer seeds than that is incomplete
    table_seeds = {
        s for sc in scenarios for mo in ("ffnn", "pgnn") for s in getattr(main_cell(cells, sc, mo), "seeds", [])
    }
    lines = [
        f"## {title}",
        "",
        "Average test MSE: per-trajectory MSE of the standardised q̈, averaged over the test trajectories. "
        "Violation rate: fraction of in-contact test samples with uᵀJ_c q̈ < 0, for the model's prediction "
        "and for the ground-truth label. " + CELL_NOTE,
        "",
        "| Environment | Model | ours | seeds | paper | " + " | ".join(METRICS[k] for k in PAPER_TABLE_COLUMNS) + " |",
        "|---|---|---|---|---|" + "---|" * len(PAPER_TABLE_COLUMNS),
    ]
    for scenario in scenarios:
        for model in ("ffnn", "pgnn"):
            cell = main_cell(cells, scenario, model)
            label = SCENARIO_LABELS.get(scenario, scenario)
            reference = paper.get((scenario, model))
            paper_text = f"{reference:.3f}" if reference is not None else "—"
            if cell is None:
                empty = " |" * len(PAPER_TABLE_COLUMNS)
                lines.append(f"| {label} | {model.upper()} | no runs (**incomplete**) | 0 | {paper_text} |{empty}")
                continue
            n = cell.metrics["mse"].n
            wanted = len(seeds_asked.get((scenario, model), set()) | table_seeds)
            seeds = f"{n}" if n >= wanted else f"{n} of {wanted} (**incomplete**)"
            lines.append(
                f"| {label} | {model.upper()} | {_cell(cell.metrics['mse'], n)} | {seeds} | {paper_text} | "
                + " | ".join(_cell(cell.metrics[k], n) for k in PAPER_TABLE_COLUMNS)
                + " |"
            )
    comparisons = [(scenario, paired_ratio(runs, scenario)) for scenario in scenarios]
    lines += [
        "",
        "Paired ratio FFNN / PGNN of the average test MSE over the seeds both models finished (> 1: PGNN "
        "better): geometric mean of the per-seed ratios [95 % percentile bootstrap CI, resampling seeds], "
        "and the two-sided exact Wilcoxon signed-rank p of the per-seed log ratios. A comparison is "
        f"resolved when the CI excludes 1 and p < {stats.ALPHA:g} (which needs at least 6 seeds).",
        "",
        "| Environment | ours | seeds | Wilcoxon p | verdict | paper |",
        "|---|---|---|---|---|---|",
    ]
    for scenario, ratio in comparisons:
        ffnn, pgnn = paper.get((scenario, "ffnn")), paper.get((scenario, "pgnn"))
        paper_ratio = f"{ffnn / pgnn:.2f}" if ffnn and pgnn else "—"
        p_text = f"{ratio.p_value:.3g}" if ratio.p_value is not None else "—"
        lines.append(
            f"| {SCENARIO_LABELS.get(scenario, scenario)} | {stats.format_estimate(ratio.ratio, ratio.ci, 3)} | "
            f"{ratio.n} | {p_text} | {stats.verdict(ratio)} | {paper_ratio} |"
        )
    lines += ["", "In words:", ""]
    lines += [
        f"- {SCENARIO_LABELS.get(scenario, scenario)}: {stats.describe(ratio)}" for scenario, ratio in comparisons
    ]
    return [*lines, ""]


def _cell(stat: Stat, n_row: int) -> str:
    """A table cell: mean [95 % CI], with its n where that differs from the row's number of seeds."""
    text = stat.format()
    return f"{text} (n = {stat.n})" if stat.mean is not None and stat.n != n_row else text


def _seeds_asked(sweep: Sweep, scenarios, regime: str) -> dict[tuple[str, str], set]:
    """Seeds each (scenario, model) was run with, finished or not, so missing seeds show as incomplete."""
    asked: dict[tuple[str, str], set] = {}
    for job in sweep.unfinished:
        if job.scenario in scenarios and job.regime == regime:
            asked.setdefault((job.scenario, job.model), set()).add(job.seed)
    return asked


def _ablation(cells: list[Cell], suffix: str = "") -> list[str]:
    scenarios = ablated_scenarios(cells)
    if not scenarios:
        return []
    lines = [
        f"## λ-schedule ablation{suffix}",
        "",
        CELL_NOTE,
        "",
        "| Environment | schedule | λ | ours | seeds | " + " | ".join(METRICS[k] for k in ABLATION_COLUMNS) + " |",
        "|---|---|---|---|---|" + "---|" * len(ABLATION_COLUMNS),
    ]
    for scenario in scenarios:
        pgnn = sorted(
            (c for c in cells if c.model == "pgnn" and c.scenario == scenario),
            key=lambda c: schedule_magnitude(c.schedule),
        )
        rows = [(None, main_cell(cells, scenario, "ffnn"))]  # the baseline, when a sweep has it
        rows += [(schedule_magnitude(c.schedule)[1], c) for c in pgnn]
        for magnitude, cell in rows:
            if cell is None:
                continue
            m = cell.metrics
            n = m["mse"].n
            schedule = "FFNN (no penalty)" if magnitude is None else f"`{cell.schedule}`"
            lam = "—" if magnitude is None else f"{magnitude:g}"
            lines.append(
                f"| {SCENARIO_LABELS.get(scenario, scenario)} | {schedule} | {lam} | {_cell(m['mse'], n)} | {n} | "
                + " | ".join(_cell(m[k], n) for k in ABLATION_COLUMNS)
                + " |"
            )
    return [*lines, ""]


def _cell_table(cells: list[Cell]) -> list[str]:
    lines = [
        CELL_NOTE,
        "",
        "| scenario | model | schedule | ours | seeds | "
        + " | ".join(METRICS[k] for k in OTHER_RUNS_COLUMNS)
        + " | regime |",
        "|---|---|---|---|---|" + "---|" * len(OTHER_RUNS_COLUMNS) + "---|",
    ]
    for c in cells:
        n = c.metrics["mse"].n
        lines.append(
            f"| {c.scenario} | {c.model} | `{c.schedule}` | {_cell(c.metrics['mse'], n)} | {n} | "
            + " | ".join(_cell(c.metrics[k], n) for k in OTHER_RUNS_COLUMNS)
            + f" | `{c.regime}` |"
        )
    return lines
