"""The "Data efficiency" section of one section key: each model trained on fewer trajectories, and its figure.

``python -m pgnn.train -m experiment=data_efficiency`` trains the conditions map's scenarios on fewer
trajectories (``data.train_trajectories``); the full-data point of a curve is the scenario's own cell.
"""

from __future__ import annotations

import dataclasses
import pathlib

import matplotlib.pyplot as plt
import matplotlib.ticker
import numpy as np

from pgnn.reporting import statistics as stats
from pgnn.reporting.collect import Run
from pgnn.reporting.figures import save_figure
from pgnn.reporting.section_key import SectionKey
from pgnn.reporting.sections.base import Scope, Section
from pgnn.reporting.tables import (
    BASELINE_MODELS,
    METRICS,
    PAPER_SCHEDULE,
    RATIO_METRIC,
    SCENARIO_LABELS,
    Cell,
    main_cell,
    model_label,
    model_sort_key,
    paired_by_seed,
)

FIGURE = "data_efficiency"  # the figure's file name, with the section key's suffix and ".png"
# Every model with cells is a curve, in model order (the baselines as the references a learned model must beat);
# these have their own colours, any other matplotlib's next.
EFFICIENCY_COLOURS = {
    "constant": "#bbbbbb",
    "rigid_body": "#1f78b4",
    "ffnn": "#7f7f7f",
    "pgnn": "#d95f02",
    "projected": "#1b9e77",
    "residual": "#7570b3",
    "residual_pgnn": "#e7298a",
    "contact_force": "#66a61e",
}
# The one-step metric of the curves: the headline one where the runs record it, else the paper-era per-joint nMSE.
HEADLINE_METRIC = "nmse_pooled"
Series = dict[str, dict[str, list["EfficiencyPoint"]]]  # base scenario -> model -> points


class DataEfficiency(Section):
    """The scenarios with runs on fewer trajectories: a table per scenario and the curves against N."""

    def __init__(self, scope: Scope) -> None:
        super().__init__(scope)
        self.series = efficiency_series(scope.cells, scope.sweep.runs, scope.key)
        self.figure = f"{FIGURE}{scope.file_suffix}.png"

    def draw(self, out: pathlib.Path) -> list[str]:
        if self.series:
            efficiency_plot(self.series, "Data efficiency" + self.scope.title_suffix, out / self.figure)
        return []

    def markdown(self) -> list[str]:
        return efficiency_markdown(self.series, self.scope.key_runs, self.scope.heading_suffix, self.figure)

    def shown(self) -> list[Cell]:
        return [p.cell for per_model in self.series.values() for points in per_model.values() for p in points]


@dataclasses.dataclass(frozen=True)
class EfficiencyPoint:
    """One point of a curve: a cell and the trajectories it learned from."""

    trajectories: int  # training + validation trajectories of the trained-on env
    cell: Cell


def efficiency_series(cells: list[Cell], runs: list[Run], key: SectionKey) -> Series:
    """Base scenario -> model -> its points in increasing training trajectories.

    For the scenarios with data-efficiency cells (``data.train_trajectories``) of ``key``; the full-data
    point is the scenario's own cell.
    """
    in_key = [c for c in cells if c.key == key]
    reduced = [c for c in in_key if c.train_trajectories is not None]
    series: dict[str, dict[str, list[EfficiencyPoint]]] = {}
    for base in sorted({c.base_scenario for c in reduced}):
        full_size = _full_size(runs, key, base)
        per_model: dict[str, list[EfficiencyPoint]] = {}
        # the learned models trained on fewer trajectories, and every baseline (its full-data point at least)
        models = {c.model for c in reduced if c.base_scenario == base} | set(BASELINE_MODELS)
        for model in sorted(models, key=model_sort_key):
            points = [
                EfficiencyPoint(c.train_trajectories, c)
                for c in reduced
                if c.base_scenario == base and c.model == model and c.schedule in ("-", PAPER_SCHEDULE)
            ]
            full = main_cell(in_key, base, model)
            if full is not None and full_size is not None:
                points.append(EfficiencyPoint(full_size, full))
            if points:
                per_model[model] = sorted(points, key=lambda p: p.trajectories)
        # a curve needs a learned model trained on fewer trajectories (a baseline stands in every protocol)
        if any(c.base_scenario == base and c.model not in BASELINE_MODELS for c in reduced):
            series[base] = per_model
    return series


def _full_size(runs: list[Run], key: SectionKey, scenario: str) -> int | None:
    """Training + validation trajectories of ``scenario``'s full-data runs (results.json ``n_trajectories``)."""
    for run in runs:
        counts = run.results.get("n_trajectories")
        if run.key == key and run.scenario == scenario and isinstance(counts, dict):
            return int(counts["train"]) + int(counts["val"])
    return None


def series_metric(per_model: dict[str, list[EfficiencyPoint]]) -> str:
    """The one-step metric of a scenario's curves: :data:`HEADLINE_METRIC` where a point records it, else nMSE."""
    found = any(p.cell.metrics[HEADLINE_METRIC].n > 0 for points in per_model.values() for p in points)
    return HEADLINE_METRIC if found else RATIO_METRIC


def efficiency_markdown(series: Series, runs: list[Run], suffix: str, figure: str) -> list[str]:
    """The section's lines: per scenario, each model's one-step metric and violation rate per size, every learned
    model paired with FFNN per size, and each model's closed-loop outcome where rolled out (none without series)."""
    if not series:
        return []
    lines = [
        f"## Data efficiency{suffix}",
        "",
        "Trained on the first N of the 54 non-test trajectories (`data.train_trajectories`; nested subsets, "
        "N = train + validation, 20 % of them, at least one, validating), tested on the same held-out "
        "trajectories; the largest N is the scenario's own run. Each cell: mean over seeds [95 % CI]; the "
        "ratio columns: FFNN / model of the one-step metric paired by seed (> 1: the model is better; geometric "
        "mean [bootstrap CI]) and the report's verdict, as in Tables 1 and 2. The one-step metric is nMSE pooled "
        "where the runs record it, else the per-joint nMSE.",
        "",
    ]
    verdicts: dict[str, list[str]] = {}  # model -> its verdicts against FFNN below the full data
    for base, per_model in series.items():
        metric = series_metric(per_model)
        models = list(per_model)
        compared = [m for m in models if m not in (*BASELINE_MODELS, "ffnn")] if "ffnn" in per_model else []
        sizes = sorted({p.trajectories for points in per_model.values() for p in points})
        columns = [f"{model_label(m)} {METRICS[metric]}" for m in models]
        columns += [f"{model_label(m)} violation rate" for m in models]
        for m in compared:
            columns += [f"FFNN / {model_label(m)} ({METRICS[metric]})", f"verdict ({model_label(m)})"]
        lines += [
            f"{SCENARIO_LABELS.get(base, base)}:",
            "",
            "| N | seeds | " + " | ".join(columns) + " |",
            "|---|---|" + "---|" * len(columns),
        ]
        for size in sizes:
            at = _cells_at(per_model, size)
            seeds = max((len(c.seeds) for c in at.values() if c is not None), default=0)
            values = [at[m].metrics[metric].format() if at[m] else "—" for m in models]
            values += [at[m].metrics["violation_rate"].format(3) if at[m] else "—" for m in models]
            for m in compared:
                ratio = _against_ffnn(runs, at["ffnn"], at[m], metric)
                verdict = stats.verdict(ratio, numerator="FFNN", denominator=model_label(m))
                values += [stats.format_estimate(ratio.ratio, ratio.ci, 3), verdict]
                reduced = any(c.train_trajectories is not None for c in (at["ffnn"], at[m]) if c)
                if ratio.p_value is not None and reduced:
                    verdicts.setdefault(m, []).append(verdict)
            lines.append(f"| {size} | {seeds} | " + " | ".join(values) + " |")
        lines.append("")
        lines += _closed_loop_table(per_model, sizes)
    n_tests = sum(len(v) for v in verdicts.values())
    for model, found in verdicts.items():
        label = model_label(model)
        lines.append(
            f"Of the {len(found)} FFNN / {label} comparisons below the full data, {label} is lower in "
            f"{found.count(f'{label} lower')} and FFNN in {found.count('FFNN lower')}, where about "
            f"{stats.ALPHA * len(found):.1f} would be resolved by chance alone."
        )
    if n_tests:
        lines.append("")
    return [*lines, f"![data efficiency]({figure})", ""]


def _cells_at(per_model: dict[str, list[EfficiencyPoint]], size: int) -> dict[str, Cell | None]:
    return {m: next((p.cell for p in points if p.trajectories == size), None) for m, points in per_model.items()}


def _against_ffnn(runs: list[Run], ffnn: Cell | None, model: Cell | None, metric: str) -> stats.PairedRatio:
    """FFNN / ``model`` of ``metric`` on one size's cells, paired by seed (no pairs where either is missing)."""
    if ffnn is None or model is None:
        return stats.PairedRatio(None, None, None, 0)

    def of(cell: Cell) -> list[Run]:
        return [r for r in runs if (r.scenario, r.model, r.schedule) == (cell.scenario, cell.model, cell.schedule)]

    return paired_by_seed(of(ffnn), of(model), metric=metric)


def _closed_loop_table(per_model: dict[str, list[EfficiencyPoint]], sizes: list[int]) -> list[str]:
    """Each rolled-out model's diverged fraction and tip tracking RMS per size (none where nothing rolled out)."""
    models = [m for m, points in per_model.items() if any(p.cell.rollouts for p in points)]
    if not models:
        return []
    columns = [f"{model_label(m)} diverged fraction" for m in models]
    columns += [f"{model_label(m)} tip tracking RMS (mm)" for m in models]
    lines = [
        "Closed loop (`python -m pgnn.rollouts`), the same cells: means over the seeds with rollouts [95 % CI] of "
        "each run's mean over its test trajectories.",
        "",
        "| N | " + " | ".join(columns) + " |",
        "|---|" + "---|" * len(columns),
    ]
    for size in sizes:
        at = _cells_at(per_model, size)
        values = []
        for key, digits in (("diverged_fraction", 3), ("tracking_rms_mm", 4)):
            values += [at[m].rollouts[key].format(digits) if at[m] and at[m].rollouts else "—" for m in models]
        lines.append(f"| {size} | " + " | ".join(values) + " |")
    return [*lines, ""]


def efficiency_plot(series: Series, title: str, path: pathlib.Path) -> None:
    """The one-step metric (top) and violation rate (bottom) against training trajectories, per scenario; bands:
    95 % CI."""
    bases = list(series)
    fig, axes = plt.subplots(2, len(bases), figsize=(4.4 * len(bases), 6.2), squeeze=False)
    for col, base in enumerate(bases):
        one_step = series_metric(series[base])
        for row, metric, label in ((0, one_step, f"test {METRICS[one_step]}"), (1, "violation_rate", "violation rate")):
            ax = axes[row][col]
            for model, points in series[base].items():
                stats_ = [p.cell.metrics[metric] for p in points]
                keep = [(p.trajectories, s) for p, s in zip(points, stats_, strict=True) if s.mean is not None]
                if not keep:
                    continue
                x = np.array([k[0] for k in keep], dtype=float)
                mean = np.array([k[1].mean for k in keep])
                low = np.array([k[1].ci.low if k[1].ci else k[1].mean for k in keep])
                high = np.array([k[1].ci.high if k[1].ci else k[1].mean for k in keep])
                colour = EFFICIENCY_COLOURS.get(model)
                ax.plot(x, mean, marker="o", color=colour, label=model_label(model))
                ax.fill_between(x, low, high, color=colour, alpha=0.2, linewidth=0)
            ax.set_xscale("log")
            sizes = sorted({p.trajectories for points in series[base].values() for p in points})
            ax.xaxis.set_major_locator(matplotlib.ticker.FixedLocator(sizes))  # the sizes trained, not 10^k
            ax.xaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
            ax.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
            if metric == one_step:
                ax.set_yscale("log")
            ax.set_xlabel("training + validation trajectories")
            ax.set_ylabel(label)
            ax.set_title(f"{SCENARIO_LABELS.get(base, base)}: {label}", fontsize=9)
            ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    save_figure(fig, path)
