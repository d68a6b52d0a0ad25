"""The "Closed-loop map" section: per condition (section key x scenario) and model, how the model fares in the loop.

Beside the conditions map (one-step FFNN / PGNN): every model with rollouts.json, baselines included, in each
(regime, protocol, excitation, prior error, scenario) cell: the fraction of its test trajectories that diverged,
the median over them of the tip's tracking RMS and of the maximum penetration, and MuJoCo's own penetration on
the same trajectories (``pgnn.rollouts``; the "Closed-loop rollouts" tables hold the means).
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
import statistics

import matplotlib.pyplot as plt
import numpy as np

from pgnn.reporting import statistics as stats
from pgnn.reporting.collect import Run
from pgnn.reporting.figures import save_figure
from pgnn.reporting.section_key import SectionKey
from pgnn.reporting.sections.base import Scope, Section, cell_text
from pgnn.reporting.sections.conditions_map import CONDITION_SCENARIOS
from pgnn.reporting.tables import SCENARIO_LABELS, Cell, Stat, main_cell, model_label, model_sort_key, rollout_value

FIGURE = "closed_loop_map"  # a heat map per section key: the file name, with the key's suffix and ".png"
# Per run: the diverged fraction (rollouts.json's mean), then medians over its test trajectories.
COLUMNS = {
    "diverged_fraction": "diverged fraction",
    "tracking_rms_mm": "median tip RMS (mm)",
    "penetration_max_mm": "median max penetration (mm)",
    "reference_penetration_max_mm": "median max penetration, MuJoCo (mm)",
    "penetration_excess_mm": "median excess over MuJoCo (mm)",
}


@dataclasses.dataclass(frozen=True)
class LoopEntry:
    """One model in one condition: each of :data:`COLUMNS` over the seeds with rollouts."""

    key: SectionKey
    scenario: str
    model: str
    seeds: list[int | None]  # the seeds with rollouts
    values: dict[str, Stat]
    cell_seeds: int = 0  # the seeds of the model's cell, with rollouts or not


def trajectory_median(run: Run, metric: str) -> float | None:
    """The median over the run's rolled-out test trajectories of ``metric`` (None where none defines it).

    ``penetration_excess_mm`` is each trajectory's maximum penetration less MuJoCo's on the same trajectory and
    window; ``tracking_rms_mm`` is defined on the trajectories whose state stayed finite (``pgnn.sim.scores``).
    """
    values = []
    for env in ((run.rollouts or {}).get("per_env") or {}).values():
        for trajectory in env.get("trajectories") or []:
            if metric == "penetration_excess_mm":
                model, mujoco = trajectory.get("penetration_max_mm"), trajectory.get("reference_penetration_max_mm")
                value = None if model is None or mujoco is None else model - mujoco
            else:
                value = trajectory.get(metric)
            if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value):
                values.append(float(value))
    return statistics.median(values) if values else None


def run_value(run: Run, metric: str) -> float | None:
    """One run's value of one of :data:`COLUMNS`."""
    return rollout_value(run, metric) if metric == "diverged_fraction" else trajectory_median(run, metric)


def rolled_out(runs: list[Run], cells: list[Cell]) -> dict[tuple[SectionKey, str, str], tuple[Cell, list[Run]]]:
    """(section key, scenario of :data:`CONDITION_SCENARIOS`, model) -> the model's cell and its runs with rollouts,
    by seed, in map order; only the models with rollouts.json.

    A model's runs are those of its table cell (:func:`pgnn.reporting.tables.main_cell`: the paper's λ schedule
    for PGNN); the runs trained on fewer trajectories or another fold are not conditions of the map.
    """
    found = {}
    for key in sorted({c.key for c in cells}):
        in_key = [c for c in cells if c.key == key]
        for scenario in CONDITION_SCENARIOS:
            rolled = {c.model for c in in_key if c.scenario == scenario and c.rollout_seeds}
            for model in sorted(rolled, key=model_sort_key):
                cell = main_cell(in_key, scenario, model)
                mine = [
                    r
                    for r in runs
                    if r.key == key and r.scenario == scenario and r.model == model and r.schedule == cell.schedule
                ]
                mine = sorted((r for r in mine if r.rollouts is not None), key=lambda r: (r.seed is None, r.seed))
                if mine:
                    found[(key, scenario, model)] = (cell, mine)
    return found


def closed_loop_map(runs: list[Run], cells: list[Cell]) -> list[LoopEntry]:
    """Every (section key, scenario, model) of :func:`rolled_out`, in map order, with :data:`COLUMNS` over seeds."""
    entries = []
    for (key, scenario, model), (cell, mine) in rolled_out(runs, cells).items():
        values = {m: Stat.of([run_value(r, m) for r in mine]) for m in COLUMNS}
        entries.append(LoopEntry(key, scenario, model, [r.seed for r in mine], values, len(cell.seeds)))
    return entries


class ClosedLoopMap(Section):
    """The map over every section key of the sweep: one row per condition and model, and its heat map."""

    def __init__(self, scope: Scope) -> None:
        super().__init__(scope)
        self.entries = closed_loop_map(scope.sweep.runs, scope.cells)
        self.figures = figures_by_key(self.entries, scope)

    def draw(self, out: pathlib.Path) -> list[str]:
        for figure, entries in self.figures.values():
            closed_loop_heatmap(entries, out / figure)
        return []

    def markdown(self) -> list[str]:
        return closed_loop_markdown(self.entries, self.figures)


def figures_by_key(entries: list[LoopEntry], scope: Scope) -> dict[SectionKey, tuple[str, list[LoopEntry]]]:
    """Section key -> its heat map's file name and its entries, in map order: one heat map per key, so each stays
    readable (a sweep of the second edition has 24 keys; one map of all of them was 16,272 pixels tall), named as
    the tables' figures are (:attr:`Scope.file_suffix`)."""
    keys = dict.fromkeys(e.key for e in entries)
    return {
        key: (f"{FIGURE}{scope.for_key(key).file_suffix}.png", [e for e in entries if e.key == key]) for key in keys
    }


def closed_loop_markdown(entries: list[LoopEntry], figures: dict[SectionKey, tuple[str, list[LoopEntry]]]) -> list[str]:
    """The section's lines: the table of every condition and model, and a heat map per section key (none without
    entries)."""
    if not entries:
        return []
    lines = [
        "## Closed-loop map: which models can a controller use?",
        "",
        "Each model in MuJoCo's place in the data generation's controller (`python -m pgnn.rollouts`; see "
        '"Closed-loop rollouts"), per condition (regime, protocol, excitation, prior error: the section key; and '
        "the scenario), baselines included. Per run: the fraction of its test trajectories that diverged (the tip "
        "5 cm from MuJoCo's, or a state no longer finite), and medians over its test trajectories of the tip's "
        "tracking RMS (over those whose state stayed finite), of the maximum penetration below the plane, of "
        "MuJoCo's own maximum penetration on the same trajectories (its soft contact lets the tip sink; over the "
        "same window, until the model diverged) and of the model's excess over it. Each cell: mean over seeds "
        f"[95 % CI of the mean: percentile bootstrap, {stats.N_RESAMPLES:,} resamples]; a single seed shows its "
        "value alone; (n = k) where a value is undefined for some of the row's runs (— for all of them); seeds: "
        "those with rollouts.json (k of n: of the model's n seeds).",
        "",
        "| regime | Environment | Model | seeds | " + " | ".join(COLUMNS.values()) + " |",
        "|---|---|---|---|" + "---|" * len(COLUMNS),
    ]
    for e in entries:
        n = len(e.seeds)
        seeds = f"{n}" if n >= e.cell_seeds else f"{n} of {e.cell_seeds}"
        values = [cell_text(e.values[m], n) for m in COLUMNS]
        scenario = SCENARIO_LABELS.get(e.scenario, e.scenario)
        lines.append(
            f"| `{e.key.label}` | {scenario} | {model_label(e.model)} | {seeds} | " + " | ".join(values) + " |"
        )
    lines.append("")
    for key, (figure, _) in figures.items():
        if len(figures) > 1:
            lines += [f"`{key.label}`:", ""]
        lines += [f"![closed-loop map{'' if len(figures) == 1 else ', ' + key.label}]({figure})", ""]
    return lines


def closed_loop_heatmap(entries: list[LoopEntry], path: pathlib.Path) -> None:
    """One section key's scenarios (rows) x models (columns), coloured by the diverged fraction; text: tip RMS and
    penetration."""
    scenarios = list(dict.fromkeys(e.scenario for e in entries))
    models = sorted({e.model for e in entries}, key=model_sort_key)
    by_cell = {(e.scenario, e.model): e for e in entries}
    grid = np.full((len(scenarios), len(models)), np.nan)
    fig, ax = plt.subplots(figsize=(2.0 + 1.6 * len(models), 1.2 + 0.8 * len(scenarios)))
    for i, scenario in enumerate(scenarios):
        for j, model in enumerate(models):
            entry = by_cell.get((scenario, model))
            if entry is None:
                continue
            diverged = entry.values["diverged_fraction"].mean
            grid[i, j] = np.nan if diverged is None else diverged
            ax.text(j, i, _heatmap_text(entry), ha="center", va="center", fontsize=6.5)
    image = ax.imshow(grid, cmap="RdYlGn_r", vmin=0.0, vmax=1.0, aspect="auto", alpha=0.8)
    ax.set_xticks(range(len(models)), [model_label(m) for m in models], rotation=25, ha="right", fontsize=8)
    ax.set_yticks(range(len(scenarios)), [SCENARIO_LABELS.get(s, s) for s in scenarios], fontsize=8)
    bar = fig.colorbar(image, ax=ax)
    bar.set_label("diverged fraction\n(mean over seeds)", fontsize=8)
    title = f"{entries[0].key.label}, closed loop: median tip RMS; median max penetration (MuJoCo's), mm"
    ax.set_title(title, fontsize=9)
    save_figure(fig, path)


def _heatmap_text(entry: LoopEntry) -> str:
    def number(metric: str) -> str:
        mean = entry.values[metric].mean
        return "—" if mean is None else stats.format_number(mean, 3)

    return (
        f"RMS {number('tracking_rms_mm')}\n"
        f"pen {number('penetration_max_mm')} ({number('reference_penetration_max_mm')})"
    )
