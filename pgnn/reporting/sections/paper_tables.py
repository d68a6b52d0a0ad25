"""The paper's Tables 1 and 2, once per section key: every model's cells beside the paper's value, FFNN / PGNN."""

from __future__ import annotations

import dataclasses
import math
import pathlib
import statistics
from typing import ClassVar

import matplotlib.pyplot as plt
import numpy as np

from pgnn.reporting import statistics as stats
from pgnn.reporting.collect import Run, Sweep
from pgnn.reporting.figures import ci_error, save_figure
from pgnn.reporting.section_key import SectionKey
from pgnn.reporting.sections.base import CELL_NOTE, HEADLINE_NOTE, NO_BASELINE, Scope, Section, cell_text
from pgnn.reporting.tables import (
    BASELINE_MODELS,
    HEADLINE_COLUMNS,
    LEADING_COLUMNS,
    METRICS,
    MODEL_COLUMNS,
    PAPER_MODELS,
    PAPER_TABLE1,
    PAPER_TABLE2,
    PAPER_TABLE_COLUMNS,
    RATIO_METRIC,
    SCENARIO_LABELS,
    TABLE1_SCENARIOS,
    TABLE2_SCENARIOS,
    Cell,
    ffnn_over_pgnn,
    main_cell,
    model_label,
    recorded,
    table_models,
)

METRICS_NOTE = (
    "nMSE: for each joint, the MSE of q̈ in physical units divided by the variance of the test set's own q̈, "
    "averaged over the joints (always predicting the test mean scores 1; lower is better). MSE phys: the MSE of "
    "q̈ in rad²/s⁴, averaged over the joints. MSE (paper's standardisation): per-trajectory MSE of q̈ "
    "standardised with the *training* environment's mean and standard deviation, averaged over the test "
    "trajectories: the metric of the paper's tables, shown beside the paper's value. MSE contact / free: that "
    "standardised MSE over the in-contact / contact-free test samples. Violation rate: fraction of in-contact "
    "test samples with uᵀJ_c q̈ < 0, for the model's prediction and for the ground-truth label."
)
NO_NMSE = "no nMSE in these results"
Row = tuple[str, str, Cell | None]  # (scenario, model, its cell; None: no runs)


@dataclasses.dataclass(frozen=True)
class PaperTableSpec:
    """One of the paper's tables: its heading, scenarios, the paper's values and its figure."""

    heading: str
    scenarios: tuple[str, ...]
    paper: dict[tuple[str, str], float]  # (scenario, model) -> the paper's average test MSE
    figure: str  # the bar chart's file name, without the section key's suffix and ".png"
    figure_title: str


class PaperTable(Section):
    """A paper table of one section key, when any of its scenarios was run there: the cells, the paired ratios."""

    spec: ClassVar[PaperTableSpec]

    def __init__(self, scope: Scope) -> None:
        super().__init__(scope)
        run_here = any(c.scenario in self.spec.scenarios for c in scope.key_cells)
        self.rows = table_rows(scope.key_cells, self.spec.scenarios) if run_here else []

    def draw(self, out: pathlib.Path) -> list[str]:
        if not self.rows:
            return []
        name = f"{self.spec.figure}{self.scope.file_suffix}.png"
        title = self.spec.figure_title + self.scope.title_suffix
        table_bars(self.scope.key_cells, self.spec.scenarios, self.spec.paper, title, out / name)
        return [name]

    def markdown(self) -> list[str]:
        if not self.rows:
            return []
        scope = self.scope
        title = self.spec.heading + scope.heading_suffix
        return _paper_table(title, self.rows, self.spec.paper, scope.sweep, scope.key_runs, scope.key, self.notes())

    def notes(self) -> list[str]:
        """Paragraphs under the table's cells."""
        return []

    def shown(self) -> list[Cell]:
        return [cell for _, _, cell in self.rows if cell is not None]


class Table1(PaperTable):
    spec = PaperTableSpec(
        "Table 1 — learning discontinuous dynamics",
        TABLE1_SCENARIOS,
        PAPER_TABLE1,
        "table1",
        "Table 1: test MSE (paper's standardisation)",
    )


class Table2(PaperTable):
    spec = PaperTableSpec(
        "Table 2 — generalising to a different contact normal",
        TABLE2_SCENARIOS,
        PAPER_TABLE2,
        "table2",
        "Table 2: generalisation to another normal",
    )

    def notes(self) -> list[str]:
        return _scale_paragraph(self.scope.key_runs)


def table_rows(cells: list[Cell], scenarios) -> list[Row]:
    """(scenario, model, cell) of each row of a paper table: per scenario, every model of the table in order.

    FFNN and PGNN have a row in every scenario (None: no runs, the table is incomplete); any other model
    of the table has one in every scenario where something was run, so a model left out of one shows. The
    cell of a model run with several λ schedules is :func:`pgnn.reporting.tables.main_cell`'s.
    """
    models = table_models(cells, scenarios)
    rows = []
    for scenario in scenarios:
        run_here = any(c.scenario == scenario for c in cells)
        found = [(scenario, model, main_cell(cells, scenario, model)) for model in models]
        rows += [row for row in found if run_here or row[1] in PAPER_MODELS]
    return rows


def _paper_table(
    title: str, rows: list[Row], paper: dict, sweep: Sweep, runs: list[Run], key: SectionKey, notes: list[str]
) -> list[str]:
    lines = _cells_table(title, rows, paper, sweep, key)
    if notes:
        lines += ["", *notes]
    scenarios = list(dict.fromkeys(scenario for scenario, _, _ in rows))
    return [*lines, *_comparisons(scenarios, runs, paper), ""]


def _cells_table(title: str, rows: list[Row], paper: dict, sweep: Sweep, key: SectionKey) -> list[str]:
    """The table's heading, notes and rows: each model's cells beside the paper's value, its seeds."""
    scenarios = list(dict.fromkeys(scenario for scenario, _, _ in rows))
    seeds_asked = _seeds_asked(sweep, scenarios, key)
    # every seed FFNN or PGNN ran in this table: a learned model's row with fewer seeds is incomplete. A
    # baseline is held only to the jobs it was given (a deterministic one may well be run once).
    table_seeds = {s for _, model, cell in rows if cell is not None and model in PAPER_MODELS for s in cell.seeds}
    cells = [cell for _, _, cell in rows]
    headline, control = recorded(cells, HEADLINE_COLUMNS), recorded(cells, MODEL_COLUMNS)
    leading = (*headline, *LEADING_COLUMNS, "mse")  # before the paper's value
    trailing = (*control, *PAPER_TABLE_COLUMNS)  # after the seeds
    columns = [*(METRICS[k] for k in leading), "paper", "seeds", *(METRICS[k] for k in trailing)]
    note = (HEADLINE_NOTE + " " if headline or control else "") + METRICS_NOTE + " " + CELL_NOTE
    lines = [
        f"## {title}",
        "",
        note,
        "",
        "| Environment | Model | " + " | ".join(columns) + " |",
        "|---|---|" + "---|" * len(columns),
    ]
    for scenario, model, cell in rows:
        reference = paper.get((scenario, model))
        paper_text = f"{reference:.3f}" if reference is not None else "—"
        if cell is None:
            missing = "no runs (**incomplete**)" if model in PAPER_MODELS else "no runs"
            values = [missing, *[""] * (len(leading) - 1), paper_text, "0", *[""] * len(trailing)]
        else:
            n = cell.metrics["mse"].n
            asked = seeds_asked.get((scenario, model), set())
            wanted = len(asked if model in BASELINE_MODELS else asked | table_seeds)
            seeds = f"{n}" if n >= wanted else f"{n} of {wanted} (**incomplete**)"
            values = [cell_text(cell.metrics[k], n) for k in leading] + [paper_text, seeds]
            values += [cell_text(cell.metrics[k], n) for k in trailing]
        lines.append("| " + " | ".join([SCENARIO_LABELS.get(scenario, scenario), model_label(model), *values]) + " |")
    if not any(cell is not None and model in BASELINE_MODELS for _, model, cell in rows):
        lines += ["", NO_BASELINE]
    return lines


def _comparisons(scenarios: list[str], runs: list[Run], paper: dict) -> list[str]:
    """FFNN / PGNN per scenario, paired by seed, beside the paper's ratio; then each verdict in words."""
    comparisons = [
        (scenario, ffnn_over_pgnn(runs, scenario, metric=RATIO_METRIC), ffnn_over_pgnn(runs, scenario, metric="mse"))
        for scenario in scenarios
    ]
    lines = [
        "",
        "Paired ratio FFNN / PGNN of nMSE over the seeds both models finished (> 1: PGNN better): geometric "
        "mean of the per-seed ratios [95 % percentile bootstrap CI, resampling seeds], and the two-sided exact "
        "Wilcoxon signed-rank p of the per-seed log ratios. A comparison is resolved when the CI excludes 1 and "
        f"p < {stats.ALPHA:g} (which needs at least 6 seeds). The same ratio of the paper's standardised MSE "
        "stands beside the paper's ratio, for comparison only (no verdict is drawn from it).",
        "",
        "| Environment | ours (nMSE) | seeds | Wilcoxon p | verdict | ours (paper's standardisation) | paper |",
        "|---|---|---|---|---|---|---|",
    ]
    for scenario, ratio, standardised in comparisons:
        ffnn, pgnn = paper.get((scenario, "ffnn")), paper.get((scenario, "pgnn"))
        paper_ratio = f"{ffnn / pgnn:.2f}" if ffnn and pgnn else "—"
        p_text = f"{ratio.p_value:.3g}" if ratio.p_value is not None else "—"
        lines.append(
            f"| {SCENARIO_LABELS.get(scenario, scenario)} | {stats.format_estimate(ratio.ratio, ratio.ci, 3)} | "
            f"{ratio.n} | {p_text} | {_verdict(ratio, standardised)} | "
            f"{stats.format_estimate(standardised.ratio, standardised.ci, 3)} | {paper_ratio} |"
        )
    lines += ["", "In words:", ""]
    for scenario, ratio, standardised in comparisons:
        label = SCENARIO_LABELS.get(scenario, scenario)
        if _no_nmse(ratio, standardised):
            lines.append(f"- {label}: {NO_NMSE} (written before nMSE was recorded): no verdict")
        else:
            lines.append(f"- {label}, nMSE: {stats.describe(ratio)}")
    return lines


def _no_nmse(ratio: stats.PairedRatio, standardised: stats.PairedRatio) -> bool:
    """Paired seeds on the standardised MSE but none on nMSE: older results, not a missing model."""
    return ratio.n == 0 and standardised.n > 0


def _verdict(ratio: stats.PairedRatio, standardised: stats.PairedRatio) -> str:
    return NO_NMSE if _no_nmse(ratio, standardised) else stats.verdict(ratio)


def _seeds_asked(sweep: Sweep, scenarios, key: SectionKey) -> dict[tuple[str, str], set]:
    """Seeds each (scenario, model) was run with, finished or not, so missing seeds show as incomplete."""
    asked: dict[tuple[str, str], set] = {}
    for job in sweep.unfinished:
        if job.scenario in scenarios and job.key == key:
            asked.setdefault((job.scenario, job.model), set()).add(job.seed)
    return asked


def _scale_paragraph(runs: list[Run]) -> list[str]:
    """Why Table 2's standardised MSEs are not comparable across environments, with these runs' scale factors.

    The factor of a scenario is the geometric mean over its runs of standardised MSE / nMSE: about the
    test environment's q̈ variance in units of the training environment's, weighted by where the errors fall.
    """
    text = (
        "Reading Table 2: the paper's standardised MSE divides each joint's error by the variance of q̈ in the "
        "*training* environment (the statistics the model standardises with), so in a transfer scenario it "
        "measures errors on the test environment in the training environment's scale: for the same relative "
        "error, a test environment whose q̈ varies more scores higher. It is not comparable across environments "
        "(between Table 2's rows, or with Table 1). nMSE divides by the variance of the test set's own q̈, so it "
        "is in the test environment's scale whichever environment the model trained on: 1 is the score of always "
        "predicting the test mean, below 1 is better than that."
    )
    transfer = [(s, *_scale_factor(runs, s)) for s in TABLE2_SCENARIOS if any(r.scenario == s for r in runs)]
    with_factor = [(s, factor, n) for s, factor, n in transfer if factor is not None]
    if with_factor:
        parts = [
            f"about {stats.format_number(factor, 2)} for {SCENARIO_LABELS.get(s, s)} ({n} runs{_envs(runs, s)})"
            for s, factor, n in with_factor
        ]
        text += (
            f" In these runs standardised MSE / nMSE (a geometric mean over a scenario's runs) is {_join(parts)}: "
            "roughly the test environment's q̈ variance in units of the training environment's"
        )
        within = [f for f, _ in (_scale_factor(runs, s) for s in TABLE1_SCENARIOS) if f is not None]
        if within:
            low, high = (stats.format_number(v, 2) for v in (min(within), max(within)))
            span = low if low == high else f"{low} to {high}"
            text += f", against {span} in Table 1, where the test environments are the training ones"
        text += "."
    elif transfer:
        text += (
            " These results have no nMSE (written before it was recorded), so Table 2 can be read only in "
            "the training environment's scale: re-run them to compare environments."
        )
    return [text]


def _scale_factor(runs: list[Run], scenario: str) -> tuple[float | None, int]:
    """Geometric mean over ``scenario``'s runs of standardised MSE / nMSE (None without both), and how many."""
    logs = [
        math.log(test["mse"]) - math.log(test["nmse"])
        for test in (r.results["test"] for r in runs if r.scenario == scenario)
        if _positive(test.get("mse")) and _positive(test.get("nmse"))
    ]
    return (math.exp(statistics.fmean(logs)), len(logs)) if logs else (None, 0)


def _envs(runs: list[Run], scenario: str) -> str:
    """The scenario's environments, "; trained on a, tested on b", from the first run that names them (else "")."""
    for run in runs:
        train, test = run.results.get("train_envs"), run.results.get("test_envs")
        if run.scenario == scenario and train and test:
            return f"; trained on {', '.join(f'`{e}`' for e in train)}, tested on {', '.join(f'`{e}`' for e in test)}"
    return ""


def _join(parts: list[str]) -> str:
    return parts[0] if len(parts) == 1 else ", ".join(parts[:-1]) + " and " + parts[-1]


def _positive(value) -> bool:
    return isinstance(value, int | float) and value > 0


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
    save_figure(fig, path)
