"""The "One-step map" section: every learned model against FFNN, per condition, on the headline one-step metrics.

Beside the closed-loop map: in each (section key, scenario) cell, every learned model's test ``nmse_pooled`` and
``tip_acc_rms`` paired by seed with FFNN's (FFNN / model, > 1: the model is better), the baselines' values beside
them, Holm's adjustment over every comparison of the map, and how many would pass by chance alone. The per-joint
nMSE of the conditions map is not used here: on the flat plane one joint's q̈ barely varies and rules it.
"""

from __future__ import annotations

import dataclasses

from pgnn.reporting import statistics as stats
from pgnn.reporting.collect import Run
from pgnn.reporting.section_key import SectionKey
from pgnn.reporting.sections.base import HEADLINE_NOTE, Scope, Section, cell_text, holm_out_of_reach
from pgnn.reporting.sections.conditions_map import CONDITION_SCENARIOS
from pgnn.reporting.tables import (
    BASELINE_MODELS,
    HEADLINE_COLUMNS,
    METRICS,
    PAPER_SCHEDULE,
    SCENARIO_LABELS,
    Cell,
    model_label,
    model_sort_key,
    paired_by_seed,
)

REFERENCE = "ffnn"  # every other learned model is paired with it


@dataclasses.dataclass(frozen=True)
class OneStepEntry:
    """One model in one condition: its cell, and (a learned model other than FFNN) its paired ratios to FFNN.

    ``against`` and ``holm_p`` map each of :data:`pgnn.reporting.tables.HEADLINE_COLUMNS` to FFNN / model, paired
    by seed, and to its Wilcoxon p after Holm's adjustment over the map; both are empty for FFNN and the baselines.
    """

    key: SectionKey
    scenario: str
    cell: Cell
    against: dict[str, stats.PairedRatio] = dataclasses.field(default_factory=dict)
    holm_p: dict[str, float | None] = dataclasses.field(default_factory=dict)

    def resolved(self, metric: str) -> bool:
        """The report's rule (:func:`pgnn.reporting.statistics.is_resolved`) on this comparison alone."""
        return metric in self.against and stats.is_resolved(self.against[metric])

    def resolved_after_holm(self, metric: str) -> bool:
        """Resolved, and still p < alpha after Holm's adjustment for the map's number of comparisons."""
        return stats.is_resolved_after_holm(self.against.get(metric), self.holm_p.get(metric))


def map_cells(runs: list[Run], cells: list[Cell]) -> list[Cell]:
    """The cells of the one-step map, in map order: per section key and scenario of :data:`CONDITION_SCENARIOS`
    with FFNN runs, its baselines, FFNN, and every other learned model.

    A model's cell is its full-data, fold-0 cell of each λ schedule; PGNN's is the paper's (λ = 50: its other
    schedules are the ablation's). A model without a prior shown again in a prior error's sections
    (:attr:`pgnn.reporting.collect.Run.shared_prior_error`) is shown once, in the exact prior's; FFNN and the
    baselines stay, as the references of the prior models beside them.
    """
    shared = {(r.key, r.scenario, r.model, r.schedule) for r in runs if r.shared_prior_error is not None}
    references = (*BASELINE_MODELS, REFERENCE)
    found = []
    for key in sorted({c.key for c in cells}):
        in_key = [c for c in cells if c.key == key and c.train_trajectories is None and c.split_seed in (None, 0)]
        for scenario in CONDITION_SCENARIOS:
            here = [c for c in in_key if c.scenario == scenario]
            if not any(c.model == REFERENCE for c in here):
                continue
            for cell in sorted(here, key=lambda c: (model_sort_key(c.model), c.schedule)):
                if (key, scenario, cell.model, cell.schedule) in shared and cell.model not in references:
                    continue
                if cell.model == "pgnn" and cell.schedule != PAPER_SCHEDULE:
                    continue
                found.append(cell)
    return found


def one_step_map(runs: list[Run], cells: list[Cell]) -> list[OneStepEntry]:
    """The entries of :func:`map_cells`, every learned model other than FFNN paired by seed with FFNN's runs of
    the same key and scenario, with Holm's adjustment over every comparison of the map."""
    shown = map_cells(runs, cells)
    entries = []
    for cell in shown:
        against = {}
        if cell.model not in (*BASELINE_MODELS, REFERENCE):
            ffnn = next(c for c in shown if (c.key, c.scenario, c.model) == (cell.key, cell.scenario, REFERENCE))
            ffnn_runs, mine = _runs_of(runs, ffnn), _runs_of(runs, cell)
            against = {m: paired_by_seed(ffnn_runs, mine, metric=m) for m in HEADLINE_COLUMNS}
        entries.append(OneStepEntry(cell.key, cell.scenario, cell, against))
    holm = stats.holm_adjust_each([{m: r.p_value for m, r in e.against.items()} for e in entries])
    return [dataclasses.replace(e, holm_p=adjusted) for e, adjusted in zip(entries, holm, strict=True)]


def _runs_of(runs: list[Run], cell: Cell) -> list[Run]:
    return [
        r
        for r in runs
        if r.key == cell.key and r.scenario == cell.scenario and r.model == cell.model and r.schedule == cell.schedule
    ]


class OneStepMap(Section):
    """The map over every section key of the sweep: one row per condition and model."""

    def __init__(self, scope: Scope) -> None:
        super().__init__(scope)
        self.entries = one_step_map(scope.sweep.runs, scope.cells)

    def markdown(self) -> list[str]:
        return one_step_markdown(self.entries)


def one_step_markdown(entries: list[OneStepEntry]) -> list[str]:
    """The section's lines: the table of every condition and model, and the count of resolved comparisons."""
    metrics = [m for m in HEADLINE_COLUMNS if any(e.cell.metrics[m].n > 0 for e in entries)]
    compared = [(e, m) for e in entries for m in metrics if e.against.get(m) and e.against[m].p_value is not None]
    if not compared:
        return []
    n_tests = len(compared)
    chance = stats.ALPHA * n_tests
    lines = [
        "## One-step map: which models predict q̈ better than FFNN?",
        "",
        HEADLINE_NOTE,
        "",
        "Per condition (the section key and the scenario), each model's test value (mean over seeds [95 % CI]), "
        "the baselines' and FFNN's beside it, and for every other learned model FFNN / model paired by seed (> 1: "
        "the model is better): geometric mean of the per-seed ratios [95 % percentile bootstrap CI] (pairs), "
        "Wilcoxon p. **Bold** with the better model named: resolved by the report's rule (CI excludes 1 and "
        f"p < {stats.ALPHA:g}); ‡: still p < {stats.ALPHA:g} after Holm's adjustment for the map's {n_tests} "
        f"comparisons (with that many tests, about {chance:.1f} would pass p < {stats.ALPHA:g} by chance if no "
        "model differed from FFNN). A learned model without a prior (PGNN) is compared once, in the exact prior's "
        "rows; FFNN and the baselines without a prior are repeated in a prior error's rows, as the references of "
        "the prior models there.",
        "",
        "| regime | Environment | Model | seeds | "
        + " | ".join(f"{METRICS[m]} | FFNN / model, {METRICS[m]}" for m in metrics)
        + " |",
        "|---|---|---|---|" + "---|---|" * len(metrics),
    ]
    for e in entries:
        n = len(e.cell.seeds)
        values = []
        for metric in metrics:
            values += [cell_text(e.cell.metrics[metric], n), _ratio_text(e, metric)]
        label = model_label(e.cell.model)
        if e.cell.schedule not in ("-", PAPER_SCHEDULE):  # a penalty on another λ schedule than the paper's
            label += f" `{e.cell.schedule}`"
        scenario = SCENARIO_LABELS.get(e.scenario, e.scenario)
        lines.append(f"| `{e.key.label}` | {scenario} | {label} | {n} | " + " | ".join(values) + " |")
    better = sum(e.resolved(m) and e.against[m].ratio > 1 for e, m in compared)
    worse = sum(e.resolved(m) and e.against[m].ratio < 1 for e, m in compared)
    after_holm = sum(e.resolved_after_holm(m) for e, m in compared)
    lines += [
        "",
        f"{better + worse} of the {n_tests} comparisons are resolved ({better} with the model better than FFNN, "
        f"{worse} with FFNN better; {after_holm} after Holm's adjustment), where about {chance:.1f} would be by "
        "chance alone.",
    ]
    lines[-1] += holm_out_of_reach(max(e.against[m].n for e, m in compared), n_tests)
    return [*lines, ""]


def _ratio_text(entry: OneStepEntry, metric: str) -> str:
    ratio = entry.against.get(metric)
    if ratio is None:
        return ""
    if ratio.ratio is None:
        return "no paired seeds"
    text = f"{stats.format_estimate(ratio.ratio, ratio.ci, 3)} ({ratio.n}), p = {ratio.p_value:.2g}"
    if entry.resolved(metric):
        better = model_label(entry.cell.model) if ratio.ratio > 1 else "FFNN"
        text = f"**{text} {better}**" + (" ‡" if entry.resolved_after_holm(metric) else "")
    return text
