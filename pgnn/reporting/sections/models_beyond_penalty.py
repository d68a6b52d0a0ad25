"""The "Models beyond the penalty" section of one section key: every other learned model against FFNN and PGNN."""

from __future__ import annotations

from pgnn.reporting import statistics as stats
from pgnn.reporting.collect import Run
from pgnn.reporting.sections.base import Section
from pgnn.reporting.sections.conditions_map import CONDITION_SCENARIOS
from pgnn.reporting.tables import (
    BASELINE_MODELS,
    PAPER_SCHEDULE,
    RATIO_METRIC,
    SCENARIO_LABELS,
    Cell,
    main_cell,
    model_label,
    paired_by_seed,
)


class ModelsBeyondPenalty(Section):
    """Each (model, λ schedule) cell that is neither a baseline, FFNN, nor the paper's PGNN, paired by seed.

    Its rows do not count as shown: each is a cell of Tables 1/2 or of "Other runs" as well, with its other metrics.
    """

    def markdown(self) -> list[str]:
        return model_comparisons_markdown(self.scope.key_runs, self.scope.key_cells, self.scope.heading_suffix)


def model_comparisons_markdown(runs: list[Run], cells: list[Cell], suffix: str) -> list[str]:
    """The section's lines for one section key's ``runs`` and ``cells``: every other learned model against FFNN.

    A model here is a (model, λ schedule) cell that is neither a baseline, FFNN, nor the paper's PGNN (λ = 50):
    PGNN with the second-order constraint, the projected FFNN, PGNN with an adaptive schedule, ...
    """
    in_key = [c for c in cells if c.train_trajectories is None and c.split_seed in (None, 0)]
    others = [
        c
        for c in in_key
        if c.model not in (*BASELINE_MODELS, "ffnn") and not (c.model == "pgnn" and c.schedule == PAPER_SCHEDULE)
    ]
    if not others:
        return []
    order = list(CONDITION_SCENARIOS)
    others.sort(key=lambda c: (order.index(c.scenario) if c.scenario in order else len(order), c.scenario, c.model))
    lines = [
        f"## Models beyond the penalty{suffix}",
        "",
        "Each model against FFNN and against the paper's PGNN (λ = 50) on the same scenario: mean test nMSE "
        "[95 % CI], and the paired ratios of nMSE over the seeds both finished (geometric mean [95 % CI]; "
        "> 1: the model is better), with the report's verdict (CI excludes 1 and Wilcoxon p < 0.05).",
        "",
        "| Environment | model | schedule | seeds | nMSE | constant (baseline) nMSE | violation rate "
        "| FFNN / model | verdict | PGNN / model | verdict |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for cell in others:
        against = []
        for reference in ("ffnn", "pgnn"):
            ratio = _paired(runs, cell, reference)
            against += [
                stats.format_estimate(ratio.ratio, ratio.ci, 3),
                stats.verdict(ratio, numerator=model_label(reference), denominator=model_label(cell.model)),
            ]
        lines.append(
            f"| {SCENARIO_LABELS.get(cell.scenario, cell.scenario)} | {model_label(cell.model)} | `{cell.schedule}` | "
            f"{len(cell.seeds)} | {cell.metrics['nmse'].format()} | {_constant_nmse(in_key, cell.scenario)} | "
            f"{cell.metrics['violation_rate'].format(3)} | " + " | ".join(against) + " |"
        )
    return [*lines, ""]


def _constant_nmse(cells: list[Cell], scenario: str) -> str:
    """The constant predictor's nMSE in ``scenario`` (the reference every learned model must beat), or —."""
    constant = main_cell(cells, scenario, "constant")
    return constant.metrics["nmse"].format() if constant is not None else "—"


def _paired(runs: list[Run], cell: Cell, reference: str) -> stats.PairedRatio:
    """``reference`` (FFNN, or the paper's PGNN) / ``cell``'s model of nMSE, paired by seed on the cell's scenario."""
    here = [r for r in runs if r.scenario == cell.scenario]
    ref = [r for r in here if r.model == reference and (reference != "pgnn" or r.schedule == PAPER_SCHEDULE)]
    model = [r for r in here if r.model == cell.model and r.schedule == cell.schedule]
    return paired_by_seed(ref, model, metric=RATIO_METRIC)
