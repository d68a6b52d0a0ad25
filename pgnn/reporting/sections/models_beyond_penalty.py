"""The "Models beyond the penalty" section of one section key: every other learned model against FFNN and PGNN."""

from __future__ import annotations

from pgnn.reporting import statistics as stats
from pgnn.reporting.collect import Run
from pgnn.reporting.sections.base import Section
from pgnn.reporting.sections.conditions_map import CONDITION_SCENARIOS
from pgnn.reporting.tables import (
    BASELINE_MODELS,
    HEADLINE_COLUMNS,
    METRICS,
    PAPER_SCHEDULE,
    RATIO_METRIC,
    SCENARIO_LABELS,
    Cell,
    main_cell,
    model_label,
    paired_by_seed,
    recorded,
)

# Beside each model's one-step metrics (nMSE and, where recorded, tables.HEADLINE_COLUMNS and ∂q̈/∂τ error),
# the constant predictor's: the trivial reference every learned model must beat.
BESIDE_CONSTANT = (*HEADLINE_COLUMNS, "tau_jacobian_error", "nmse")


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
    metrics = (*recorded(others, BESIDE_CONSTANT[:-1]), "nmse")
    pairs = " | ".join(f"{METRICS[k]} | constant (baseline) {METRICS[k]}" for k in metrics)
    lines = [
        f"## Models beyond the penalty{suffix}",
        "",
        "Each model against FFNN and against the paper's PGNN (λ = 50) on the same scenario: mean test "
        + ", ".join(METRICS[k] for k in metrics)
        + " [95 % CI]"
        + (", each beside the constant predictor's" if len(metrics) > 1 else "")
        + ", and the paired ratios of nMSE over the seeds both finished (geometric mean [95 % CI]; > 1: the "
        "model is better), with the report's verdict (CI excludes 1 and Wilcoxon p < 0.05).",
        "",
        f"| Environment | model | schedule | seeds | {pairs} | violation rate "
        "| FFNN / model | verdict | PGNN / model | verdict |",
        "|---|---|---|---|" + "---|---|" * len(metrics) + "---|---|---|---|---|",
    ]
    for cell in others:
        against = []
        for reference in ("ffnn", "pgnn"):
            ratio = _paired(runs, cell, reference)
            against += [
                stats.format_estimate(ratio.ratio, ratio.ci, 3),
                stats.verdict(ratio, numerator=model_label(reference), denominator=model_label(cell.model)),
            ]
        constant = main_cell(in_key, cell.scenario, "constant")
        beside = [(cell.metrics[k].format(), constant.metrics[k].format() if constant else "—") for k in metrics]
        lines.append(
            f"| {SCENARIO_LABELS.get(cell.scenario, cell.scenario)} | {model_label(cell.model)} | `{cell.schedule}` | "
            f"{len(cell.seeds)} | " + " | ".join(v for pair in beside for v in pair) + " | "
            f"{cell.metrics['violation_rate'].format(3)} | " + " | ".join(against) + " |"
        )
    return [*lines, ""]


def _paired(runs: list[Run], cell: Cell, reference: str) -> stats.PairedRatio:
    """``reference`` (FFNN, or the paper's PGNN) / ``cell``'s model of nMSE, paired by seed on the cell's scenario."""
    here = [r for r in runs if r.scenario == cell.scenario]
    ref = [r for r in here if r.model == reference and (reference != "pgnn" or r.schedule == PAPER_SCHEDULE)]
    model = [r for r in here if r.model == cell.model and r.schedule == cell.schedule]
    return paired_by_seed(ref, model, metric=RATIO_METRIC)
