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
    PAPER_SCHEDULE,
    RATIO_METRIC,
    SCENARIO_LABELS,
    Cell,
    ffnn_over_pgnn,
    main_cell,
    model_label,
)

FIGURE = "data_efficiency"  # the figure's file name, with the section key's suffix and ".png"
# The models of the data-efficiency curves, in legend order: the constant predictor (the training mean) as the
# reference a learned model must beat, then the learned ones.
EFFICIENCY_MODELS = ("constant", "ffnn", "pgnn", "projected")
EFFICIENCY_COLOURS = {"constant": "#bbbbbb", "ffnn": "#7f7f7f", "pgnn": "#d95f02", "projected": "#1b9e77"}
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
        for model in EFFICIENCY_MODELS:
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


def efficiency_markdown(series: Series, runs: list[Run], suffix: str, figure: str) -> list[str]:
    """The section's lines: nMSE and violation rate per model and size, FFNN / PGNN (none without series)."""
    if not series:
        return []
    lines = [
        f"## Data efficiency{suffix}",
        "",
        "Trained on the first N of the 54 non-test trajectories (`data.train_trajectories`; nested subsets, "
        "N = train + validation, 20 % of them, at least one, validating), tested on the same held-out "
        "trajectories; the largest N is the scenario's own run. Each cell: mean over seeds [95 % CI]; the "
        "ratio column: FFNN / PGNN of nMSE paired by seed, as in Tables 1 and 2.",
        "",
    ]
    verdicts = []  # FFNN / PGNN below the full data (the full-data rows are the conditions map's cells)
    for base, per_model in series.items():
        models = [m for m in EFFICIENCY_MODELS if m in per_model]
        sizes = sorted({p.trajectories for points in per_model.values() for p in points})
        columns = [f"{model_label(m)} nMSE" for m in models] + [f"{model_label(m)} violation rate" for m in models]
        lines += [
            f"{SCENARIO_LABELS.get(base, base)}:",
            "",
            "| N | seeds | " + " | ".join(columns) + " | FFNN / PGNN (nMSE) | verdict |",
            "|---|---|" + "---|" * len(columns) + "---|---|",
        ]
        for size in sizes:
            at = {m: next((p.cell for p in per_model[m] if p.trajectories == size), None) for m in models}
            seeds = max((len(c.seeds) for c in at.values() if c is not None), default=0)
            nmse = [at[m].metrics["nmse"].format() if at[m] else "—" for m in models]
            violation = [at[m].metrics["violation_rate"].format(3) if at[m] else "—" for m in models]
            scenario = next((c.scenario for c in at.values() if c is not None), base)
            ratio = ffnn_over_pgnn([r for r in runs if r.scenario == scenario], scenario, metric=RATIO_METRIC)
            verdict = stats.verdict(ratio)
            if ratio.p_value is not None and any(c.train_trajectories is not None for c in at.values() if c):
                verdicts.append(verdict)
            lines.append(
                f"| {size} | {seeds} | "
                + " | ".join(nmse + violation)
                + f" | {stats.format_estimate(ratio.ratio, ratio.ci, 3)} | {verdict} |"
            )
        lines.append("")
    if verdicts:
        lines += [
            f"Of the {len(verdicts)} FFNN / PGNN comparisons below the full data, PGNN is lower in "
            f"{verdicts.count('PGNN lower')} and FFNN in {verdicts.count('FFNN lower')}, where about "
            f"{stats.ALPHA * len(verdicts):.1f} would be resolved by chance alone.",
            "",
        ]
    return [*lines, f"![data efficiency]({figure})", ""]


def efficiency_plot(series: Series, title: str, path: pathlib.Path) -> None:
    """nMSE (top) and violation rate (bottom) against training trajectories, per scenario; bands: 95 % CI."""
    bases = list(series)
    fig, axes = plt.subplots(2, len(bases), figsize=(4.4 * len(bases), 6.2), squeeze=False)
    for col, base in enumerate(bases):
        for row, metric, label in ((0, "nmse", "test nMSE"), (1, "violation_rate", "violation rate")):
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
            if metric == "nmse":
                ax.set_yscale("log")
            ax.set_xlabel("training + validation trajectories")
            ax.set_ylabel(label)
            ax.set_title(f"{SCENARIO_LABELS.get(base, base)}: {label}", fontsize=9)
            ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    save_figure(fig, path)
