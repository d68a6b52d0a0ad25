"""The "Folds" section of one section key: the same scenario on other trajectory splits (``data.split_seed``)."""

from __future__ import annotations

import numpy as np

from pgnn.reporting import statistics as stats
from pgnn.reporting.collect import Run
from pgnn.reporting.sections.base import Section
from pgnn.reporting.tables import PAPER_SCHEDULE, RATIO_METRIC, SCENARIO_LABELS, Cell, ffnn_over_pgnn, model_label


class Folds(Section):
    """Each fold's mean nMSE per model and FFNN / PGNN per fold, on the seeds every fold ran."""

    def markdown(self) -> list[str]:
        return folds_markdown(self.scope.key_runs, self.scope.heading_suffix)

    def shown(self) -> list[Cell]:
        """Every cell of a fold other than 0 (they learned from other data: not rows of the other tables)."""
        return [c for c in self.scope.key_cells if c.split_seed not in (None, 0)]


def folds_markdown(runs: list[Run], suffix: str) -> list[str]:
    """The section's lines: each fold's mean nMSE per model, and FFNN / PGNN per fold.

    Only the seeds that every fold ran are used (fold 0's other seeds are left out), so the columns differ by
    the split alone. A scenario appears when some of its runs use another fold than 0 (``experiment=folds``).
    """
    full = [r for r in runs if r.train_trajectories is None and r.schedule in ("-", PAPER_SCHEDULE)]
    bases = sorted({r.base_scenario for r in full if r.fold != 0})
    if not bases:
        return []
    lines = [
        f"## Folds{suffix}",
        "",
        "The same scenario on other trajectory splits (`data.split_seed`: disjoint test sets of 6 trajectories; "
        "fold 0 is the split of every other table). Mean test nMSE over the seeds every fold ran, and the paired "
        "FFNN / PGNN ratio (geometric mean over those seeds); the spread: largest / smallest fold mean.",
        "",
    ]
    for base in bases:
        mine = [r for r in full if r.base_scenario == base]
        folds = sorted({r.fold for r in mine})
        seeds = set.intersection(*({r.seed for r in mine if r.fold == f} for f in folds))
        lines += [
            f"{SCENARIO_LABELS.get(base, base)} (seeds {', '.join(str(s) for s in sorted(seeds, key=str))}):",
            "",
            "| model | " + " | ".join(f"fold {f}" for f in folds) + " | spread |",
            "|---|" + "---|" * len(folds) + "---|",
        ]
        for model in ("constant", "ffnn", "pgnn"):  # the constant predictor (one seed) as the reference
            row = []
            for fold in folds:
                values = [
                    r.results["test"].get("nmse")
                    for r in mine
                    if r.model == model and r.seed in seeds and r.fold == fold
                ]
                values = [v for v in values if v is not None]
                row.append(float(np.mean(values)) if values else None)
            present = [v for v in row if v is not None]
            spread = stats.format_number(max(present) / min(present), 3) if present and min(present) > 0 else "—"
            cells = [stats.format_number(v, 4) if v is not None else "—" for v in row]
            lines.append(f"| {model_label(model)} | " + " | ".join(cells) + f" | {spread} |")
        ratios = []
        for fold in folds:
            in_fold = [r for r in mine if r.seed in seeds and r.fold == fold]
            scenario = in_fold[0].scenario if in_fold else base  # "flat (fold 1)": the fold's own cells
            ratio = ffnn_over_pgnn(in_fold, scenario, metric=RATIO_METRIC)
            ratios.append(stats.format_number(ratio.ratio, 3) if ratio.ratio is not None else "—")
        lines += ["| FFNN / PGNN | " + " | ".join(ratios) + " | |", ""]
    return lines
