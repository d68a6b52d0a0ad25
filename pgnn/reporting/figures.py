"""Report figures: grouped bars for the paper's tables, and the λ-ablation plots."""

from __future__ import annotations

import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from pgnn.reporting.tables import SCENARIO_LABELS, Cell, Stat, ablated_scenarios, main_cell


def table_bars(cells: list[Cell], scenarios: tuple[str, ...], paper: dict, title: str, path: pathlib.Path) -> None:
    """Ours (mean over seeds, bars to its 95 % CI) beside the paper's value, per scenario and model."""
    series = [
        ("ffnn", "ours", "#8c8c8c"),
        ("pgnn", "ours", "#d95f02"),
        ("ffnn", "paper", "#cccccc"),
        ("pgnn", "paper", "#fdb863"),
    ]
    width = 0.2
    fig, ax = plt.subplots(figsize=(1.8 + 2.2 * len(scenarios), 3.6))
    x = np.arange(len(scenarios))
    for k, (model, source, colour) in enumerate(series):
        means, errs = [], []
        for scenario in scenarios:
            if source == "paper":
                means.append(paper.get((scenario, model), np.nan))
                errs.append((0.0, 0.0))
            else:
                cell = main_cell(cells, scenario, model)
                stat = cell.metrics["mse"] if cell else None
                means.append(stat.mean if stat and stat.mean is not None else np.nan)
                errs.append(ci_error(stat))
        label = f"{model.upper()} ({source})"
        yerr = None if source == "paper" else np.transpose(errs)  # the paper gives no spread
        ax.bar(x + (k - 1.5) * width, means, width, yerr=yerr, capsize=3, color=colour, label=label)
    ax.set_xticks(x, [SCENARIO_LABELS.get(s, s) for s in scenarios])
    ax.set_ylabel("average test MSE (standardised; bars: 95 % CI)")
    ax.set_yscale("log")  # ours and the paper's differ by orders of magnitude
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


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
    fig.tight_layout()
    paths.append(directory / f"ablation_mse_vs_lambda{suffix}.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)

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
    fig.tight_layout()
    paths.append(directory / f"ablation_tradeoff{suffix}.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    return paths


def _defined(cell: Cell, *metrics: str) -> bool:
    """Whether every one of ``metrics`` has a mean over the cell's runs (a run may not have recorded one)."""
    return all(cell.metrics[m].mean is not None for m in metrics)


def ci_error(stat: Stat | None) -> tuple[float, float]:
    """Distances from the mean down and up to the 95 % CI's bounds, for an error bar; 0 without a CI."""
    if stat is None or stat.mean is None or stat.ci is None:
        return 0.0, 0.0
    return stat.mean - stat.ci.low, stat.ci.high - stat.mean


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
