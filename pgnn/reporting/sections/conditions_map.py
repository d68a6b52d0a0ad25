"""The "Conditions map" section: FFNN / PGNN per (section key, scenario), its violation rates, and its heat map.

``python -m pgnn.train -m experiment=conditions`` gives every (regime, scenario) cell FFNN and PGNN runs over
10 seeds; the map reads them from the cells of :func:`pgnn.reporting.tables.group`.
"""

from __future__ import annotations

import dataclasses
import pathlib

import matplotlib.pyplot as plt
import numpy as np

from pgnn.reporting import statistics as stats
from pgnn.reporting.collect import Run
from pgnn.reporting.figures import save_figure
from pgnn.reporting.section_key import SectionKey
from pgnn.reporting.sections.base import Scope, Section
from pgnn.reporting.tables import RATIO_METRIC, SCENARIO_LABELS, Cell, Stat, ffnn_over_pgnn, main_cell

FIGURE = "conditions_map.png"
# The map's columns: in distribution (Table 1), across the contact normal (Table 2), in radius.
CONDITION_SCENARIOS = ("flat", "incline", "all", "flat_to_incline", "incline_to_flat", "flat_radius", "incline_radius")


@dataclasses.dataclass(frozen=True)
class MapEntry:
    """One (section key, scenario) cell of the conditions map: the paired FFNN / PGNN nMSE ratio and violation rates."""

    key: SectionKey
    scenario: str
    ratio: stats.PairedRatio
    violation: dict[str, Stat]  # model -> its test violation rate over seeds
    violation_true: Stat | None = None  # the test labels' own violation rate (the reference for both models)
    holm_p: float | None = None  # the Wilcoxon p adjusted for every comparison of the map (Holm)

    @property
    def resolved(self) -> bool:
        """The report's rule (:func:`pgnn.reporting.statistics.is_resolved`) on this comparison alone."""
        return stats.is_resolved(self.ratio)

    @property
    def resolved_after_holm(self) -> bool:
        """Resolved, and still p < alpha after Holm's adjustment for the map's number of comparisons."""
        return stats.is_resolved_after_holm(self.ratio, self.holm_p)


def conditions_map(runs: list[Run], cells: list[Cell]) -> list[MapEntry]:
    """Every (section key, scenario of :data:`CONDITION_SCENARIOS`) with FFNN and PGNN (λ = 50) runs, in map order.

    FFNN and PGNN have no prior: their runs shown again in a prior error's sections (``Run.shared_prior_error``)
    are left out, so that each comparison is counted once.
    """
    runs = [r for r in runs if r.shared_prior_error is None]
    entries = []
    for key in sorted({r.key for r in runs}):
        mine = [r for r in runs if r.key == key]
        in_key = [c for c in cells if c.key == key]
        for scenario in CONDITION_SCENARIOS:
            ratio = ffnn_over_pgnn(mine, scenario, metric=RATIO_METRIC)
            if ratio.n == 0:
                continue
            model_cells = {m: main_cell(in_key, scenario, m) for m in ("ffnn", "pgnn")}
            violation = {m: cell.metrics["violation_rate"] for m, cell in model_cells.items() if cell is not None}
            # the labels are the same test samples for every model and seed: FFNN's cell carries their rate
            truth = model_cells["ffnn"]
            violation_true = truth.metrics.get("violation_rate_true") if truth is not None else None
            entries.append(MapEntry(key, scenario, ratio, violation, violation_true))
    adjusted = stats.holm_adjust([e.ratio.p_value for e in entries])
    return [dataclasses.replace(e, holm_p=p) for e, p in zip(entries, adjusted, strict=True)]


class ConditionsMap(Section):
    """The map over every section key of the sweep: the ratio table, the violation-rate table, the heat map."""

    def __init__(self, scope: Scope) -> None:
        super().__init__(scope)
        self.entries = conditions_map(scope.sweep.runs, scope.cells)

    def draw(self, out: pathlib.Path) -> list[str]:
        if self.entries:
            conditions_heatmap(self.entries, out / FIGURE)
        return []

    def markdown(self) -> list[str]:
        return conditions_markdown(self.entries, FIGURE)


def conditions_markdown(entries: list[MapEntry], figure: str) -> list[str]:
    """The section's lines: the ratio table, the violation-rate table and the heat map (none without entries)."""
    if not entries:
        return []
    keys = list(dict.fromkeys(e.key for e in entries))
    scenarios = [s for s in CONDITION_SCENARIOS if any(e.scenario == s for e in entries)]
    by_key = {(e.key, e.scenario): e for e in entries}
    n_tests = sum(e.ratio.p_value is not None for e in entries)
    lines = [
        "## Conditions map: when does the penalty help?",
        "",
        "FFNN / PGNN (λ = 50) of the test nMSE, paired by seed (> 1: PGNN better): geometric mean of the per-seed "
        "ratios [95 % percentile bootstrap CI], seeds in parentheses. **Bold** with the better model named: "
        f"resolved by the report's rule (CI excludes 1 and Wilcoxon p < {stats.ALPHA:g}); ‡: still p < "
        f"{stats.ALPHA:g} after Holm's adjustment for the map's {n_tests} comparisons (with that many tests, "
        f"about {stats.ALPHA * n_tests:.1f} would pass p < {stats.ALPHA:g} by chance if the penalty did nothing). "
        "Columns: the paper's scenarios (in distribution), its transfer across the contact normal, and the "
        "largest circle radius held out (extrapolation in radius).",
        "",
    ]
    lines += _map_table(keys, scenarios, by_key, _map_cell)
    resolved = sum(e.resolved for e in entries)
    most_seeds = max(e.ratio.n for e in entries)
    lines += [
        "",
        f"{resolved} of the {n_tests} comparisons are resolved, where about {stats.ALPHA * n_tests:.1f} would be "
        "by chance alone.",
    ]
    if n_tests and stats.smallest_p_value(most_seeds) * n_tests >= stats.ALPHA:
        lines[-1] += (
            f" With {most_seeds} seeds the exact test's smallest p is {stats.smallest_p_value(most_seeds):.3g}, so "
            f"after Holm's adjustment for {n_tests} comparisons no cell can reach p < {stats.ALPHA:g}: ‡ is out of "
            "reach at this size (more seeds, or fewer comparisons, would be needed)."
        )
    lines += [
        "",
        "Violation rate (fraction of in-contact test samples with uᵀJ_c q̈ < 0), FFNN → PGNN, means over seeds, "
        "and in parentheses that of the test set's true q̈ (which is not 0 where the contact slides: the "
        "first-order constraint is then not what the truth obeys, so a rate below the truth's is no sign of "
        "a better model):",
        "",
    ]
    lines += _map_table(keys, scenarios, by_key, _violation_cell)
    lines += ["", f"![conditions map]({figure})"]
    return [*lines, ""]


def _map_table(keys, scenarios, by_key: dict, cell) -> list[str]:
    """A section key x scenario table whose cells are ``cell(entry)`` (— where the map has no entry)."""
    lines = [
        "| regime | " + " | ".join(SCENARIO_LABELS.get(s, s) for s in scenarios) + " |",
        "|---|" + "---|" * len(scenarios),
    ]
    for key in keys:
        row = [cell(by_key[(key, s)]) if (key, s) in by_key else "—" for s in scenarios]
        lines.append(f"| `{key.label}` | " + " | ".join(row) + " |")
    return lines


def _violation_cell(entry: MapEntry) -> str:
    ffnn, pgnn = (entry.violation.get(m) for m in ("ffnn", "pgnn"))
    if ffnn is None or pgnn is None or ffnn.mean is None or pgnn.mean is None:
        return "—"
    text = f"{stats.format_number(ffnn.mean, 3)} → {stats.format_number(pgnn.mean, 3)}"
    truth = entry.violation_true
    if truth is not None and truth.mean is not None:
        text += f" (truth {stats.format_number(truth.mean, 3)})"
    return text


def _map_cell(entry: MapEntry) -> str:
    text = f"{stats.format_estimate(entry.ratio.ratio, entry.ratio.ci, 3)} ({entry.ratio.n})"
    if entry.resolved:
        better = "PGNN" if entry.ratio.ratio > 1 else "FFNN"
        text = f"**{text} {better}**" + (" ‡" if entry.resolved_after_holm else "")
    return text


def conditions_heatmap(entries: list[MapEntry], path: pathlib.Path) -> None:
    """The map as a heat map of log2(FFNN / PGNN): orange where PGNN is better, grey-blue where FFNN is."""
    keys = list(dict.fromkeys(e.key for e in entries))
    scenarios = [s for s in CONDITION_SCENARIOS if any(e.scenario == s for e in entries)]
    grid = np.full((len(keys), len(scenarios)), np.nan)
    by_key = {(e.key, e.scenario): e for e in entries}
    for i, key in enumerate(keys):
        for j, scenario in enumerate(scenarios):
            entry = by_key.get((key, scenario))
            if entry is not None and entry.ratio.ratio:
                grid[i, j] = np.log2(entry.ratio.ratio)
    limit = max(float(np.nanmax(np.abs(grid))) if np.isfinite(grid).any() else 1.0, 0.25)
    fig, ax = plt.subplots(figsize=(1.5 + 1.45 * len(scenarios), 1.2 + 0.75 * len(keys)))
    image = ax.imshow(grid, cmap="PuOr_r", vmin=-limit, vmax=limit, aspect="auto")
    for i, key in enumerate(keys):
        for j, scenario in enumerate(scenarios):
            entry = by_key.get((key, scenario))
            if entry is None or entry.ratio.ratio is None:
                continue
            text = stats.format_number(entry.ratio.ratio, 3)
            if entry.ratio.ci is not None:
                low, high = (stats.format_number(v, 2) for v in (entry.ratio.ci.low, entry.ratio.ci.high))
                text += f"\n[{low}, {high}]"
            weight = "bold" if entry.resolved else "normal"
            dark = abs(grid[i, j]) > 0.6 * limit  # the colour map's ends are dark: white text there
            ax.text(
                j,
                i,
                text + (" ‡" if entry.resolved_after_holm else ""),
                ha="center",
                va="center",
                fontsize=7,
                fontweight=weight,
                color="white" if dark else "black",
            )
            if entry.resolved:
                ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, linewidth=2, edgecolor="black"))
    ax.set_xticks(
        range(len(scenarios)), [SCENARIO_LABELS.get(s, s) for s in scenarios], rotation=25, ha="right", fontsize=8
    )
    ax.set_yticks(range(len(keys)), [key.label for key in keys], fontsize=8)
    bar = fig.colorbar(image, ax=ax)
    bar.set_label("log2(FFNN / PGNN nMSE); > 0: PGNN better", fontsize=8)
    ax.set_title("FFNN / PGNN test nMSE [95 % CI]; boxed: resolved", fontsize=9)
    save_figure(fig, path)
