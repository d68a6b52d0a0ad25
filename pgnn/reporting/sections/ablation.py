"""The "λ-schedule ablation" section of one section key: PGNN over its λ schedules beside the references."""

from __future__ import annotations

import pathlib

import matplotlib.pyplot as plt
import numpy as np

from pgnn.reporting.figures import ci_error, save_figure
from pgnn.reporting.sections.base import CELL_NOTE, HEADLINE_NOTE, NO_BASELINE, Scope, Section, cell_text
from pgnn.reporting.tables import (
    ABLATION_COLUMNS,
    BASELINE_MODELS,
    HEADLINE_COLUMNS,
    METRICS,
    MODEL_COLUMNS,
    SCENARIO_LABELS,
    Cell,
    ablated_scenarios,
    main_cell,
    model_label,
    recorded,
    table_models,
)

Row = tuple[str, float | None, Cell]  # (scenario, the λ a PGNN schedule settles at or None, cell)


class Ablation(Section):
    """The scenarios run with more than one PGNN λ schedule: a table, MSE against λ and the trade-off plot."""

    def __init__(self, scope: Scope) -> None:
        super().__init__(scope)
        self.rows = ablation_rows(scope.key_cells)

    def draw(self, out: pathlib.Path) -> list[str]:
        if not ablated_scenarios(self.scope.key_cells):
            return []
        return [p.name for p in ablation_plots(self.scope.key_cells, out, suffix=self.scope.file_suffix)]

    def markdown(self) -> list[str]:
        return ablation_markdown(self.rows, self.scope.heading_suffix)

    def shown(self) -> list[Cell]:
        return [cell for _, _, cell in self.rows]


def ablation_rows(cells: list[Cell]) -> list[Row]:
    """(scenario, λ, cell) of each λ-ablation row: the baselines and FFNN (λ None), then PGNN in increasing λ."""
    rows: list[Row] = []
    for scenario in ablated_scenarios(cells):
        references = [m for m in table_models(cells, (scenario,)) if m in (*BASELINE_MODELS, "ffnn")]
        rows += [(scenario, None, c) for c in (main_cell(cells, scenario, m) for m in references) if c is not None]
        pgnn = sorted(
            (c for c in cells if c.model == "pgnn" and c.scenario == scenario),
            key=lambda c: schedule_magnitude(c.schedule),
        )
        rows += [(scenario, schedule_magnitude(c.schedule)[1], c) for c in pgnn]
    return rows


def ablation_markdown(rows: list[Row], suffix: str = "") -> list[str]:
    """The section's lines (none without rows)."""
    if not rows:
        return []
    cells = [cell for _, _, cell in rows]
    leading = (*recorded(cells, HEADLINE_COLUMNS), "nmse", "mse")  # before the seeds
    trailing = (*recorded(cells, MODEL_COLUMNS), *ABLATION_COLUMNS)
    columns = [*(METRICS[k] for k in leading), "seeds", *(METRICS[k] for k in trailing)]
    note = (
        CELL_NOTE if len(leading) == 2 and len(trailing) == len(ABLATION_COLUMNS) else HEADLINE_NOTE + " " + CELL_NOTE
    )
    lines = [
        f"## λ-schedule ablation{suffix}",
        "",
        note,
        "",
        "| Environment | schedule | λ | " + " | ".join(columns) + " |",
        "|---|---|---|" + "---|" * len(columns),
    ]
    for scenario, magnitude, cell in rows:
        m = cell.metrics
        n = m["mse"].n
        if magnitude is None:
            schedule = "FFNN (no penalty)" if cell.model == "ffnn" else model_label(cell.model)
        else:
            schedule = f"`{cell.schedule}`"
        lam = "—" if magnitude is None else f"{magnitude:g}"
        values = [*(cell_text(m[k], n) for k in leading), str(n), *(cell_text(m[k], n) for k in trailing)]
        lines.append(f"| {SCENARIO_LABELS.get(scenario, scenario)} | {schedule} | {lam} | " + " | ".join(values) + " |")
    if not any(cell.model in BASELINE_MODELS for _, _, cell in rows):
        lines += ["", NO_BASELINE]
    return [*lines, ""]


def ablation_plots(cells: list[Cell], directory: pathlib.Path, *, suffix: str = "") -> list[pathlib.Path]:
    """Test MSE against λ per schedule, and MSE against violation rate (the trade-off); ``suffix`` ends the names."""
    scenarios = ablated_scenarios(cells)
    pgnn = [c for c in cells if c.model == "pgnn" and c.scenario in scenarios]
    paths = []
    fig, axes = plt.subplots(1, len(scenarios), figsize=(4.2 * len(scenarios), 3.4), squeeze=False)
    for ax, scenario in zip(axes[0], scenarios, strict=True):
        for name, points in schedule_series(pgnn, scenario).items():
            ax.errorbar(
                [p[0] for p in points],
                [p[1].metrics["mse"].mean for p in points],
                yerr=np.transpose([ci_error(p[1].metrics["mse"]) for p in points]),
                marker="o",
                capsize=3,
                label=name,
            )
        ffnn = main_cell(cells, scenario, "ffnn")
        if ffnn and ffnn.metrics["mse"].mean is not None:
            ax.axhline(ffnn.metrics["mse"].mean, color="grey", linestyle="--", label="FFNN")
        ax.set_xscale("log")
        ax.set_xlabel("λ")
        ax.set_ylabel("average test MSE")
        ax.set_title(SCENARIO_LABELS.get(scenario, scenario))
        ax.legend(fontsize=8)
    paths.append(directory / f"ablation_mse_vs_lambda{suffix}.png")
    save_figure(fig, paths[-1])

    fig, axes = plt.subplots(1, len(scenarios), figsize=(4.2 * len(scenarios), 3.6), squeeze=False)
    for ax, scenario in zip(axes[0], scenarios, strict=True):
        for name, points in schedule_series(pgnn, scenario).items():
            points = [p for p in points if _defined(p[1], "mse", "violation_rate")]
            rates = [p[1].metrics["violation_rate"].mean for p in points]
            mses = [p[1].metrics["mse"].mean for p in points]
            ax.plot(rates, mses, marker="o", label=name)
            for (magnitude, _), rate, mse in zip(points, rates, mses, strict=True):
                ax.annotate(f"{magnitude:g}", (rate, mse), fontsize=6, xytext=(3, 3), textcoords="offset points")
        ffnn = main_cell(cells, scenario, "ffnn")
        if ffnn and _defined(ffnn, "mse", "violation_rate"):
            rate, mse = ffnn.metrics["violation_rate"].mean, ffnn.metrics["mse"].mean
            ax.scatter([rate], [mse], marker="s", color="grey", label="FFNN", zorder=3)
        ax.set_yscale("log")
        ax.set_xlabel("violation rate (uᵀJ_c q̈ < 0 in contact)")
        ax.set_ylabel("average test MSE")
        ax.set_title(f"{SCENARIO_LABELS.get(scenario, scenario)}: accuracy vs consistency (labels: λ)", fontsize=9)
        ax.legend(fontsize=8)
    paths.append(directory / f"ablation_tradeoff{suffix}.png")
    save_figure(fig, paths[-1])
    return paths


def _defined(cell: Cell, *metrics: str) -> bool:
    """Whether every one of ``metrics`` has a mean over the cell's runs (a run may not have recorded one)."""
    return all(cell.metrics[m].mean is not None for m in metrics)


def schedule_series(cells: list[Cell], scenario: str) -> dict[str, list[tuple[float, Cell]]]:
    """A scenario's cells by schedule name, each as (λ it settles at, cell) in increasing λ."""
    series: dict[str, list[tuple[float, Cell]]] = {}
    for cell in (c for c in cells if c.scenario == scenario):
        name, magnitude = schedule_magnitude(cell.schedule)
        series.setdefault(name, []).append((magnitude, cell))
    return {name: sorted(points, key=lambda p: p[0]) for name, points in sorted(series.items())}


def schedule_magnitude(schedule: str) -> tuple[str, float]:
    """``constant(value=50.0)`` -> ``('constant', 50.0)``; the λ a schedule settles at (``floor`` or ``value``),
    or for an adaptive schedule (annealing, relobralo) the λ it starts at (``start``)."""
    name, _, inner = schedule.partition("(")
    params = dict(p.split("=", 1) for p in inner.rstrip(")").split(", ") if "=" in p)
    for key in ("value", "floor", "start"):
        if key in params:
            return name, float(params[key])
    return name, float("nan")
