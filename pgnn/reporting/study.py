"""The study's views of the runs: the conditions map (regime x scenario) and the data-efficiency curves.

``python -m pgnn.train -m experiment=conditions`` gives every (regime, scenario) cell FFNN and PGNN
runs over 10 seeds; ``experiment=data_efficiency`` the same scenarios trained on fewer trajectories
(``data.train_trajectories``). Both are read from the cells of :func:`pgnn.reporting.tables.group`.
"""

from __future__ import annotations

import dataclasses
import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import matplotlib.ticker
import numpy as np

from pgnn.reporting import statistics as stats
from pgnn.reporting.collect import Run
from pgnn.reporting.tables import (
    BASELINE_MODELS,
    PAPER_SCHEDULE,
    RATIO_METRIC,
    SCENARIO_LABELS,
    Cell,
    Stat,
    main_cell,
    model_label,
    paired_by_seed,
    paired_ratio,
)

# The map's columns: in distribution (Table 1), across the contact normal (Table 2), in radius.
CONDITION_SCENARIOS = ("flat", "incline", "all", "flat_to_incline", "incline_to_flat", "flat_radius", "incline_radius")
# The models of the data-efficiency curves, in legend order: the constant predictor (the training mean) as the
# reference a learned model must beat, then the learned ones.
EFFICIENCY_MODELS = ("constant", "ffnn", "pgnn", "projected")
EFFICIENCY_COLOURS = {"constant": "#bbbbbb", "ffnn": "#7f7f7f", "pgnn": "#d95f02", "projected": "#1b9e77"}


@dataclasses.dataclass(frozen=True)
class MapEntry:
    """One (regime, scenario) cell of the conditions map: the paired FFNN / PGNN nMSE ratio and violation rates."""

    regime: str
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
        return self.resolved and self.holm_p is not None and self.holm_p < stats.ALPHA


def conditions_map(runs: list[Run], cells: list[Cell]) -> list[MapEntry]:
    """Every (regime, scenario) of :data:`CONDITION_SCENARIOS` with FFNN and PGNN (λ = 50) runs, in map order."""
    entries = []
    for regime in sorted({r.regime for r in runs}):
        mine = [r for r in runs if r.regime == regime]
        in_regime = [c for c in cells if c.regime == regime]
        for scenario in CONDITION_SCENARIOS:
            ratio = paired_ratio(mine, scenario, metric=RATIO_METRIC)
            if ratio.n == 0:
                continue
            model_cells = {m: main_cell(in_regime, scenario, m) for m in ("ffnn", "pgnn")}
            violation = {m: cell.metrics["violation_rate"] for m, cell in model_cells.items() if cell is not None}
            # the labels are the same test samples for every model and seed: FFNN's cell carries their rate
            truth = model_cells["ffnn"]
            violation_true = truth.metrics.get("violation_rate_true") if truth is not None else None
            entries.append(MapEntry(regime, scenario, ratio, violation, violation_true))
    adjusted = stats.holm_adjust([e.ratio.p_value for e in entries])
    return [dataclasses.replace(e, holm_p=p) for e, p in zip(entries, adjusted, strict=True)]


def conditions_markdown(entries: list[MapEntry], figure: str | None) -> list[str]:
    """The "Conditions map" section: the ratio table, the violation-rate table and the heat map."""
    if not entries:
        return []
    regimes = list(dict.fromkeys(e.regime for e in entries))
    scenarios = [s for s in CONDITION_SCENARIOS if any(e.scenario == s for e in entries)]
    by_key = {(e.regime, e.scenario): e for e in entries}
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
    lines += _map_table(regimes, scenarios, by_key, _map_cell)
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
    lines += _map_table(regimes, scenarios, by_key, _violation_cell)
    if figure:
        lines += ["", f"![conditions map]({figure})"]
    return [*lines, ""]


def _map_table(regimes, scenarios, by_key: dict, cell) -> list[str]:
    """A regime x scenario table whose cells are ``cell(entry)`` (— where the map has no entry)."""
    lines = [
        "| regime | " + " | ".join(SCENARIO_LABELS.get(s, s) for s in scenarios) + " |",
        "|---|" + "---|" * len(scenarios),
    ]
    for regime in regimes:
        row = [cell(by_key[(regime, s)]) if (regime, s) in by_key else "—" for s in scenarios]
        lines.append(f"| `{regime}` | " + " | ".join(row) + " |")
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
    regimes = list(dict.fromkeys(e.regime for e in entries))
    scenarios = [s for s in CONDITION_SCENARIOS if any(e.scenario == s for e in entries)]
    grid = np.full((len(regimes), len(scenarios)), np.nan)
    by_key = {(e.regime, e.scenario): e for e in entries}
    for i, regime in enumerate(regimes):
        for j, scenario in enumerate(scenarios):
            entry = by_key.get((regime, scenario))
            if entry is not None and entry.ratio.ratio:
                grid[i, j] = np.log2(entry.ratio.ratio)
    limit = max(float(np.nanmax(np.abs(grid))) if np.isfinite(grid).any() else 1.0, 0.25)
    fig, ax = plt.subplots(figsize=(1.5 + 1.45 * len(scenarios), 1.2 + 0.75 * len(regimes)))
    image = ax.imshow(grid, cmap="PuOr_r", vmin=-limit, vmax=limit, aspect="auto")
    for i, regime in enumerate(regimes):
        for j, scenario in enumerate(scenarios):
            entry = by_key.get((regime, scenario))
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
    ax.set_yticks(range(len(regimes)), regimes, fontsize=8)
    bar = fig.colorbar(image, ax=ax)
    bar.set_label("log2(FFNN / PGNN nMSE); > 0: PGNN better", fontsize=8)
    ax.set_title("FFNN / PGNN test nMSE [95 % CI]; boxed: resolved", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


@dataclasses.dataclass(frozen=True)
class EfficiencyPoint:
    trajectories: int  # training + validation trajectories of the trained-on env
    cell: Cell


def efficiency_series(cells: list[Cell], runs: list[Run], regime: str) -> dict[str, dict[str, list[EfficiencyPoint]]]:
    """Base scenario -> model -> its points in increasing training trajectories.

    For the scenarios with data-efficiency cells (``data.train_trajectories``) in ``regime``; the full-data
    point is the scenario's own cell.
    """
    in_regime = [c for c in cells if c.regime == regime]
    reduced = [c for c in in_regime if c.train_trajectories is not None]
    series: dict[str, dict[str, list[EfficiencyPoint]]] = {}
    for base in sorted({c.base_scenario for c in reduced}):
        full_size = _full_size(runs, regime, base)
        per_model: dict[str, list[EfficiencyPoint]] = {}
        for model in EFFICIENCY_MODELS:
            points = [
                EfficiencyPoint(c.train_trajectories, c)
                for c in reduced
                if c.base_scenario == base and c.model == model and c.schedule in ("-", PAPER_SCHEDULE)
            ]
            full = main_cell(in_regime, base, model)
            if full is not None and full_size is not None:
                points.append(EfficiencyPoint(full_size, full))
            if points:
                per_model[model] = sorted(points, key=lambda p: p.trajectories)
        # a curve needs a learned model trained on fewer trajectories (a baseline stands in every protocol)
        if any(c.base_scenario == base and c.model not in BASELINE_MODELS for c in reduced):
            series[base] = per_model
    return series


def _full_size(runs: list[Run], regime: str, scenario: str) -> int | None:
    """Training + validation trajectories of ``scenario``'s full-data runs (results.json ``n_trajectories``)."""
    for run in runs:
        counts = run.results.get("n_trajectories")
        if run.regime == regime and run.scenario == scenario and isinstance(counts, dict):
            return int(counts["train"]) + int(counts["val"])
    return None


def efficiency_markdown(
    series: dict[str, dict[str, list[EfficiencyPoint]]], runs: list[Run], suffix: str, figure: str | None
) -> list[str]:
    """The "Data efficiency" section of one regime: nMSE and violation rate per model and size, FFNN / PGNN."""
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
            ratio = paired_ratio([r for r in runs if r.scenario == scenario], scenario, metric=RATIO_METRIC)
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
    if figure:
        lines += [f"![data efficiency]({figure})", ""]
    return lines


def efficiency_plot(series: dict[str, dict[str, list[EfficiencyPoint]]], title: str, path: pathlib.Path) -> None:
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
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def folds_markdown(runs: list[Run], suffix: str) -> list[str]:
    """The "Folds" section of one regime: each fold's mean nMSE per model, and FFNN / PGNN per fold.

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
            ratio = paired_ratio(in_fold, scenario, metric=RATIO_METRIC)
            ratios.append(stats.format_number(ratio.ratio, 3) if ratio.ratio is not None else "—")
        lines += ["| FFNN / PGNN | " + " | ".join(ratios) + " | |", ""]
    return lines


TIP_HEIGHT_SCENARIOS = ("incline", "flat")  # the trajectory shown: the 45° plane's first (contact is made and broken)
TIP_HEIGHT_MODELS = {"ffnn": "#7f7f7f", "pgnn": "#d95f02"}


def tip_height_examples(runs: list[Run]) -> dict[str, dict]:
    """Regime -> one rolled-out test trajectory of FFNN and PGNN (the same trajectory, the lowest seed both have).

    Each value: ``{"scenario", "seed", "index", "traces": {model: trace}, "diverged_s": {model: s or None}}``,
    from rollouts.json's per-trajectory ``trace`` (``pgnn.sim.closed_loop.height_trace``).
    """
    examples = {}
    for regime in sorted({r.regime for r in runs}):
        for scenario in TIP_HEIGHT_SCENARIOS:
            by_model: dict[str, dict] = {}
            for run in runs:
                if run.regime != regime or run.scenario != scenario or run.rollouts is None:
                    continue
                if run.model not in TIP_HEIGHT_MODELS or run.schedule not in ("-", PAPER_SCHEDULE):
                    continue
                for env in (run.rollouts.get("per_env") or {}).values():
                    for trajectory in env.get("trajectories") or []:
                        if "trace" in trajectory:
                            by_model.setdefault(run.model, {})[(run.seed, trajectory["index"])] = trajectory
            common = sorted(set.intersection(*(set(v) for v in by_model.values())), key=str) if by_model else []
            if len(by_model) == len(TIP_HEIGHT_MODELS) and common:
                seed, index = common[0]
                chosen = {model: by_model[model][(seed, index)] for model in TIP_HEIGHT_MODELS}
                examples[regime] = {
                    "scenario": scenario,
                    "seed": seed,
                    "index": index,
                    "traces": {model: t["trace"] for model, t in chosen.items()},
                    "diverged_s": {model: t.get("time_to_divergence_s") for model, t in chosen.items()},
                }
                break
    return examples


def tip_height_figure(examples: dict[str, dict], path: pathlib.Path, *, margin_mm: float = 15.0) -> None:
    """Tip height above the plane against time, MuJoCo's and each model's closed loop, one panel per regime.

    A model's curve ends where it diverged (5 cm from MuJoCo's tip; marked x): past that its height says
    nothing about contact. The axis spans MuJoCo's heights with ``margin_mm`` on either side; a model beyond
    it is drawn at the edge.
    """
    # each panel its own time axis: fast's circles last 1 s, the other regimes' 10 s
    fig, axes = plt.subplots(len(examples), 1, figsize=(8.0, 2.3 * len(examples)), squeeze=False)
    for ax, (regime, example) in zip(axes[:, 0], examples.items(), strict=True):
        first = next(iter(example["traces"].values()))
        t = np.asarray(first["t_s"], dtype=float)
        reference = np.asarray(first["reference_height_m"], dtype=float) * 1e3
        low, high = float(np.nanmin(reference)) - margin_mm, float(np.nanmax(reference)) + margin_mm
        ax.plot(t, reference, color="black", linewidth=1.2, label="MuJoCo (truth)")
        for model, trace in example["traces"].items():
            height = np.array([np.nan if h is None else h for h in trace["model_height_m"]], dtype=float) * 1e3
            diverged = example["diverged_s"].get(model)
            shown = t <= diverged if diverged is not None else np.ones_like(t, dtype=bool)
            colour = TIP_HEIGHT_MODELS[model]
            label = model_label(model) + (f" (diverged at {diverged:.2f} s)" if diverged is not None else "")
            ax.plot(t[shown], np.clip(height[shown], low, high), color=colour, linewidth=1.0, label=label)
            if diverged is not None and shown.any():
                last = int(np.flatnonzero(shown)[-1])
                ax.plot(t[last], np.clip(height[last], low, high), marker="x", color=colour, markersize=7)
        ax.axhline(0.0, color="#999999", linewidth=0.6)
        ax.set_ylim(low, high)
        ax.set_ylabel("tip height (mm)")
        ax.set_title(
            f"regime {regime}: {SCENARIO_LABELS.get(example['scenario'], example['scenario'])}, test trajectory "
            f"{example['index']}, seed {example['seed']}",
            fontsize=8,
        )
        ax.legend(fontsize=7, loc="upper right")
        ax.set_xlabel("time (s)", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def model_comparisons_markdown(runs: list[Run], cells: list[Cell], regime: str, suffix: str) -> list[str]:
    """The "Models beyond the penalty" section of one regime: every other learned model against FFNN, paired by seed.

    A model here is a (model, λ schedule) cell that is neither a baseline, FFNN, nor the paper's PGNN (λ = 50):
    PGNN with the second-order constraint, the projected FFNN, PGNN with an adaptive schedule, ...
    """
    in_regime = [c for c in cells if c.regime == regime and c.train_trajectories is None and c.split_seed in (None, 0)]
    others = [
        c
        for c in in_regime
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
    mine = [r for r in runs if r.regime == regime]
    for cell in others:
        against = []
        for reference in ("ffnn", "pgnn"):
            ratio = _paired(mine, cell, reference)
            against += [
                stats.format_estimate(ratio.ratio, ratio.ci, 3),
                stats.verdict(ratio, numerator=model_label(reference), denominator=model_label(cell.model)),
            ]
        lines.append(
            f"| {SCENARIO_LABELS.get(cell.scenario, cell.scenario)} | {model_label(cell.model)} | `{cell.schedule}` | "
            f"{len(cell.seeds)} | {cell.metrics['nmse'].format()} | {_constant_nmse(in_regime, cell.scenario)} | "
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
