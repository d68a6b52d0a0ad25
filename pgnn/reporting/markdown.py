"""REPORT.md and results.csv from collected runs.

Paths in both are relative to the sources' common parent directory (see :func:`path_labeller`),
so a report committed from one machine names no directory of that machine.
"""

from __future__ import annotations

import csv
import io
import math
import os
import pathlib
import statistics
from collections.abc import Callable

from pgnn.reporting import statistics as stats
from pgnn.reporting.collect import Run, Sweep
from pgnn.reporting.figures import schedule_magnitude
from pgnn.reporting.study import (
    conditions_map,
    conditions_markdown,
    efficiency_markdown,
    efficiency_series,
    folds_markdown,
    model_comparisons_markdown,
)
from pgnn.reporting.tables import (
    ABLATION_COLUMNS,
    BASELINE_MODELS,
    LEADING_COLUMNS,
    METRICS,
    OTHER_RUNS_COLUMNS,
    PAPER_MODELS,
    PAPER_SCHEDULE,
    PAPER_TABLE1,
    PAPER_TABLE2,
    PAPER_TABLE_COLUMNS,
    RATIO_METRIC,
    ROLLOUT_METRICS,
    SCENARIO_LABELS,
    TABLE1_SCENARIOS,
    TABLE2_SCENARIOS,
    Cell,
    Stat,
    ablated_scenarios,
    main_cell,
    model_label,
    model_sort_key,
    paired_ratio,
    rollout_value,
    table_models,
)

CSV_COLUMNS = (
    "scenario",
    "regime",
    "model",
    "schedule",
    "seed",
    "protocol",
    "trained_as",  # the scenario that trained it, for a run scored as one of its scenario's cells
    "train_trajectories",
    "split_seed",
    "nmse",
    "mse_phys",
    "mse",
    "mse_pooled",
    "mse_contact",
    "mse_free",
    "violation_rate",
    "violation_mean",
    "violation_rate_true",
    "violation_mean_true",
    "epochs_run",
    "best_epoch",
    "wall_time_s",
    "throughput_samples_per_s",
    "group_members",
    *(f"rollout_{key.replace('.', '_')}" for key in ROLLOUT_METRICS),  # rollouts.json means (pgnn.rollouts)
    "rollout_trajectories",
    "path",
)


def results_csv(sweep: Sweep, sources: list[pathlib.Path] | None = None) -> str:
    """One row per finished run; ``path`` relative to the sources' common parent when ``sources`` are given."""
    label = path_labeller(sources) if sources else str
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=CSV_COLUMNS)
    writer.writeheader()
    for run in sorted(sweep.runs, key=lambda r: (r.regime, r.scenario, r.model, r.schedule, str(r.seed))):
        test = run.results["test"]
        writer.writerow(
            {
                "scenario": run.scenario,
                "regime": run.regime,
                "model": run.model,
                "schedule": run.schedule,
                "seed": run.seed,
                "protocol": run.protocol,
                "trained_as": run.results.get("trained_as") or run.base_scenario,
                "train_trajectories": run.train_trajectories,
                "split_seed": run.results.get("split_seed"),
                **{k: test.get(k) for k in CSV_COLUMNS if k in test},
                **{
                    k: run.results.get(k)
                    for k in ("epochs_run", "best_epoch", "wall_time_s", "throughput_samples_per_s")
                },
                "group_members": (run.results.get("group") or {}).get("members"),
                **{f"rollout_{key.replace('.', '_')}": rollout_value(run, key) for key in ROLLOUT_METRICS},
                "rollout_trajectories": (run.rollouts or {}).get("n_trajectories"),
                "path": label(run.path),
            }
        )
    return out.getvalue()


def path_labeller(sources: list[pathlib.Path]) -> Callable[[pathlib.Path], str]:
    """A function that writes a path under ``sources`` relative to their common parent directory.

    The parent of the common directory when that is one of the sources (a single sweep shows
    as ``<sweep dir name>/...``), so every label starts with the name of a source. Paths are
    made absolute lexically (symbolic links are not resolved, as ``rglob`` found them).
    """
    absolute = [os.path.abspath(s) for s in sources]
    base = os.path.commonpath(absolute)
    if base in absolute:
        base = os.path.dirname(base)

    def label(path: pathlib.Path) -> str:
        relative = os.path.relpath(os.path.abspath(path), base)
        return pathlib.Path(relative).as_posix() if not relative.startswith("..") else pathlib.Path(path).name

    return label


def regimes_of(cells: list[Cell]) -> list[str]:
    """The contact regimes the cells were run in, sorted."""
    return sorted({c.regime for c in cells})


def report_markdown(sweep: Sweep, cells: list[Cell], sources: list[pathlib.Path], figures: list[str]) -> str:
    """The whole report: completeness, Table 1, Table 2 and the λ ablation (once per contact regime), figures.

    Every cell no table shows as a row (another scenario, a model's other λ schedules) is listed under
    "Other runs".
    """
    regimes = regimes_of(cells)
    label = path_labeller(sources)
    lines = ["# pgnn report", "", "Sources: " + ", ".join(f"`{label(s)}`" for s in sources)]
    lines += ["(paths in this report are relative to the sources' common parent directory)", ""]
    lines += ["Contact regime: " + ", ".join(f"`{r}`" for r in regimes) + ' (`regime=`, README "Data").', ""]
    lines += _completeness(sweep, label)
    lines += conditions_markdown(conditions_map(sweep.runs, cells), _inline(figures, CONDITIONS_FIGURE))
    if TIP_HEIGHT_FIGURE in figures:
        lines += [
            "## Closed loop: one test trajectory per regime",
            "",
            "The tip's height above the plane when FFNN and PGNN (λ = 50) replace MuJoCo's forward dynamics in "
            'the controller (`python -m pgnn.rollouts`, the "Closed-loop rollouts" tables below), against MuJoCo\'s '
            "own trajectory, on the same test trajectory and seed; heights beyond the axes are drawn at its edge.",
            "",
            f"![tip height]({TIP_HEIGHT_FIGURE})",
            "",
        ]
    tables = [
        ("Table 1 — learning discontinuous dynamics", TABLE1_SCENARIOS, PAPER_TABLE1),
        ("Table 2 — generalising to a different contact normal", TABLE2_SCENARIOS, PAPER_TABLE2),
    ]
    shown: set[int] = set()  # id() of every cell shown as a row of a table
    for regime in regimes:  # runs of different regimes learn from different data: never one table
        in_regime = [c for c in cells if c.regime == regime]
        runs = [r for r in sweep.runs if r.regime == regime]
        suffix = f" (regime `{regime}`)" if len(regimes) > 1 else ""
        for title, scenarios, paper in tables:
            if any(c.scenario in scenarios for c in in_regime):
                rows = table_rows(in_regime, scenarios)
                shown |= {id(cell) for _, _, cell in rows if cell is not None}
                notes = _scale_paragraph(runs) if scenarios == TABLE2_SCENARIOS else []
                lines += _paper_table(title + suffix, rows, paper, sweep, runs, regime, notes)
        ablation = ablation_rows(in_regime)
        shown |= {id(cell) for _, _, cell in ablation}
        lines += _ablation(ablation, suffix)
        lines += _rollouts(rollout_rows(in_regime), runs, suffix, [label(s) for s in sources], sweep)
        series = efficiency_series(cells, sweep.runs, regime)
        shown |= {id(p.cell) for per_model in series.values() for points in per_model.values() for p in points}
        lines += efficiency_markdown(series, runs, suffix, _inline(figures, efficiency_figure(regime, len(regimes))))
        lines += folds_markdown(runs, suffix)
        lines += model_comparisons_markdown(runs, cells, regime, suffix)
        shown |= {id(c) for c in in_regime if c.split_seed not in (None, 0)}  # in the Folds section
    other = sorted(
        (c for c in cells if id(c) not in shown),
        key=lambda c: (c.regime, c.scenario, model_sort_key(c.model), c.schedule),
    )
    if other:  # other scenarios, and the λ schedules of a model beside the one its table row shows
        lines += ["## Other runs", "", *_cell_table(other), ""]
    rest = [f for f in figures if f not in INLINE_FIGURES and not f.startswith(EFFICIENCY_FIGURE)]
    if rest:
        lines += ["## Figures", "", *[f"![{f}]({f})" for f in rest], ""]
    return "\n".join(lines)


CONDITIONS_FIGURE = "conditions_map.png"
TIP_HEIGHT_FIGURE = "rollout_tip_height.png"
EFFICIENCY_FIGURE = "data_efficiency"
INLINE_FIGURES = (CONDITIONS_FIGURE, TIP_HEIGHT_FIGURE)  # shown in their sections, not under "Figures"


def efficiency_figure(regime: str, n_regimes: int) -> str:
    """The data-efficiency figure's file name of a regime (named after it when the report has several)."""
    return f"{EFFICIENCY_FIGURE}_{regime_file_suffix(regime)}.png" if n_regimes > 1 else f"{EFFICIENCY_FIGURE}.png"


def regime_file_suffix(regime: str) -> str:
    """A regime (with its protocol) as a file-name part: ``smooth, protocol budget`` -> ``smooth_budget``."""
    return regime.replace(", protocol ", "_").replace(" ", "_")


def _inline(figures: list[str], name: str) -> str | None:
    return name if name in figures else None


def table_rows(cells: list[Cell], scenarios) -> list[tuple[str, str, Cell | None]]:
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


def ablation_rows(cells: list[Cell]) -> list[tuple[str, float | None, Cell]]:
    """(scenario, λ, cell) of each λ-ablation row: the baselines and FFNN (λ None), then PGNN in increasing λ."""
    rows: list[tuple[str, float | None, Cell]] = []
    for scenario in ablated_scenarios(cells):
        references = [m for m in table_models(cells, (scenario,)) if m in (*BASELINE_MODELS, "ffnn")]
        rows += [(scenario, None, c) for c in (main_cell(cells, scenario, m) for m in references) if c is not None]
        pgnn = sorted(
            (c for c in cells if c.model == "pgnn" and c.scenario == scenario),
            key=lambda c: schedule_magnitude(c.schedule),
        )
        rows += [(scenario, schedule_magnitude(c.schedule)[1], c) for c in pgnn]
    return rows


def rollout_rows(cells: list[Cell]) -> list[tuple[str, str, Cell]]:
    """(scenario, row label, cell) of each row of the rollouts table: the cells with rollouts, as Tables 1/2 order them.

    Scenarios in Table 1's then Table 2's order, then any other alphabetically; within one, the models in
    :func:`pgnn.reporting.tables.model_sort_key` order, labelled as in the tables. A model with rollouts of
    several λ schedules shows each, :func:`pgnn.reporting.tables.main_cell`'s first, named by its schedule.
    """
    rolled = [c for c in cells if c.rollout_seeds]
    order = [*TABLE1_SCENARIOS, *TABLE2_SCENARIOS]
    scenarios = sorted({c.scenario for c in rolled}, key=lambda s: (order.index(s) if s in order else len(order), s))
    rows = []
    for scenario in scenarios:
        for model in sorted({c.model for c in rolled if c.scenario == scenario}, key=model_sort_key):
            mine = [c for c in rolled if c.scenario == scenario and c.model == model]
            main = main_cell(cells, scenario, model)
            mine.sort(key=lambda c: (c is not main, c.schedule))
            for cell in mine:
                label = model_label(model) + (f" `{cell.schedule}`" if len(mine) > 1 else "")
                rows.append((scenario, label, cell))
    return rows


def _rollouts(
    rows: list[tuple[str, str, Cell]], runs: list[Run], suffix: str, sources: list[str], sweep: Sweep
) -> list[str]:
    """The "Closed-loop rollouts" table, when any run has rollouts; the runs without them and the command."""
    if not rows:
        return []
    rolled = [r for r in runs if r.rollouts is not None]
    steps = sorted({(env["settings"]["timestep_s"], env["settings"]["integrator"]) for env in _envs_rolled(rolled)})
    step_text = " or ".join(f"h = {stats.format_number(h * 1e3, 3)} ms, MuJoCo's `{name}`" for h, name in steps)
    step_text = step_text or "`env.sim.timestep`, `env.sim.integrator`"
    settings = [r.rollouts.get("settings") or {} for r in rolled]
    threshold = sorted({s.get("threshold_m") for s in settings if s.get("threshold_m") is not None})
    stride = sorted({s.get("stride") for s in settings if s.get("stride") is not None})
    threshold_text = " or ".join(f"{stats.format_number(t * 100, 3)} cm" for t in threshold) or "5 cm"
    stride_text = " or ".join(str(s) for s in stride) or "10"
    horizons = ", ".join(key.split(".")[1] for key in ROLLOUT_METRICS if key.startswith("open_loop"))
    columns = ["seeds", "trajectories per run", *ROLLOUT_METRICS.values()]
    lines = [
        f"## Closed-loop rollouts{suffix}",
        "",
        "Each run's model takes the place of MuJoCo's forward dynamics, and of nothing else "
        "(`python -m pgnn.rollouts`, `rollouts.json`): from each test trajectory's recorded start, the data "
        "generation's computed-torque controller (the same gains and reference) computes τ from the model's own "
        "state at every simulation step, u and φ come from MuJoCo's collision detection at that state, and the "
        f"model's q̈ is integrated as MuJoCo's integrator steps the arm ({step_text}: semi-implicit Euler with the "
        "joint damping implicit; MuJoCo's own dynamics stepped this way reproduce its trajectory). A trajectory "
        f"has diverged once the tip is {threshold_text} from MuJoCo's tip at the same instant, or its state stops "
        "being finite.",
        "",
        "- Tip tracking RMS: the tip's distance from MuJoCo's tip at the same instant, RMS over the whole "
        "trajectory (over the trajectories whose state stayed finite).",
        "- Penetration: depth of the tip below the plane's surface, its maximum and its integral over time. The "
        "MuJoCo columns are the simulator's own on the same trajectories (its soft contact lets the tip sink a "
        "little): a model is no worse than the simulator where its penetration is no larger.",
        f"- Open-loop q RMS: from MuJoCo's states every {stride_text} recorded samples, the recorded torques "
        f"applied and the model integrated for {horizons} steps; RMS over start points and joints of the "
        "joint-position error (a trajectory where the model's state stopped being finite is left out of it).",
        "- Each run's value is the mean over its test trajectories; each cell the mean over seeds [95 % CI of "
        f"the mean: percentile bootstrap, {stats.N_RESAMPLES:,} resamples]; a single seed shows its value alone; "
        "(n = k) where a metric is undefined for some of the row's runs (— for all of them).",
        "",
        "| Environment | Model | " + " | ".join(columns) + " |",
        "|---|---|" + "---|" * len(columns),
    ]
    for scenario, label, cell in rows:
        n = len(cell.rollout_seeds)
        seeds = f"{n}" if n == len(cell.seeds) else f"{n} of {len(cell.seeds)}"
        counts = sorted(set(cell.rollout_trajectories))
        trajectories = f"{counts[0]}" if len(counts) == 1 else f"{counts[0]}–{counts[-1]}"
        values = [seeds, trajectories, *(_cell(cell.rollouts[k], n) for k in ROLLOUT_METRICS)]
        lines.append("| " + " | ".join([SCENARIO_LABELS.get(scenario, scenario), label, *values]) + " |")
    missing = [r for r in runs if r.rollouts is None]
    if missing:
        stale = {s.path.parent for s in sweep.stale_rollouts} & {r.path for r in missing}

        # data-efficiency, other-fold and λ-ablation runs are rarely rolled out (the README's study does not):
        # say how many, so that a table without them does not read as an unfinished study
        def trained_on_less(run: Run) -> bool:
            return run.train_trajectories is not None or run.fold != 0

        subsets = sum(map(trained_on_less, missing))
        other_schedules = sum(not trained_on_less(r) and r.schedule not in ("-", PAPER_SCHEDULE) for r in missing)
        parts = []
        if stale:
            parts.append(
                f"{len(stale)} of them an out-of-date one, written for an earlier result in the same directory"
            )
        if subsets:
            parts.append(f"{subsets} of them trained on fewer trajectories or on a fold other than 0")
        if other_schedules:
            parts.append(
                f"{other_schedules} of them PGNN with a λ schedule other than the paper's (λ = 50 constant), "
                "as the λ ablation's are"
            )
        because = f" ({'; '.join(parts)})" if parts else ""
        lines += [
            "",
            f"{len(missing)} of {len(runs)} runs have no rollouts.json{because} and are not in this table; "
            f"make them with `python -m pgnn.rollouts {' '.join(sources)}` (from the sources' common parent "
            "directory), then report again.",
        ]
    return [*lines, ""]


def _envs_rolled(runs: list[Run]) -> list[dict]:
    """The per-env reports of the runs' rollouts.json files."""
    return [env for r in runs for env in (r.rollouts.get("per_env") or {}).values() if "settings" in env]


def _completeness(sweep: Sweep, label: Callable[[pathlib.Path], str]) -> list[str]:
    found = sweep.finished_jobs
    lines = ["## Completeness", ""]
    if sweep.expected_jobs is not None:
        status = "complete" if found >= sweep.expected_jobs and not sweep.unfinished else "**INCOMPLETE**"
        lines.append(f"{found} of {sweep.expected_jobs} expected jobs finished: {status}.")
    else:
        lines.append(f"{found} finished runs (no multirun.yaml to say how many were expected).")
    if sweep.unfinished:
        lines += ["", f"{len(sweep.unfinished)} jobs started but left no results.json (failed, killed or running):"]
        lines += [f"- `{label(u.path)}` ({u.scenario}, {u.model}, seed {u.seed})" for u in sweep.unfinished]
    if sweep.skipped:
        lines += ["", "Unusable results files:", *[f"- `{label(s.path)}`: {s.reason}" for s in sweep.skipped]]
    if sweep.repeats:
        lines += ["", f"{len(sweep.repeats)} runs repeat a setting and seed already found; each is counted once:"]
        lines += [f"- `{label(r.path)}` repeats `{label(r.kept)}` ({r.agreement})" for r in sweep.repeats]
    return [*lines, ""]


CELL_NOTE = (
    f"Each cell: mean over seeds [95 % CI of the mean: percentile bootstrap, {stats.N_RESAMPLES:,} resamples]; "
    "a single seed shows its value alone; (n = k) where a metric is missing for some of the row's seeds "
    "(— where it is missing for all: results written before that metric was recorded). "
    "With few seeds the bootstrap interval is narrow (with 3 it is the seeds' range)."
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
NO_BASELINE = (
    "No baseline was run for this table (none of "
    + ", ".join(f"`model={m}`" for m in BASELINE_MODELS)
    + "): there is no reference predictor to read the learned models against."
)
NO_NMSE = "no nMSE in these results"


def _paper_table(
    title: str,
    rows: list[tuple[str, str, Cell | None]],
    paper: dict,
    sweep: Sweep,
    runs: list[Run],
    regime: str,
    notes: list[str],
) -> list[str]:
    scenarios = list(dict.fromkeys(scenario for scenario, _, _ in rows))
    seeds_asked = _seeds_asked(sweep, scenarios, regime)
    # every seed FFNN or PGNN ran in this table: a learned model's row with fewer seeds is incomplete. A
    # baseline is held only to the jobs it was given (a deterministic one may well be run once).
    table_seeds = {s for _, model, cell in rows if cell is not None and model in PAPER_MODELS for s in cell.seeds}
    columns = [*(METRICS[k] for k in LEADING_COLUMNS), METRICS["mse"], "paper", "seeds"]
    columns += [METRICS[k] for k in PAPER_TABLE_COLUMNS]
    lines = [
        f"## {title}",
        "",
        METRICS_NOTE + " " + CELL_NOTE,
        "",
        "| Environment | Model | " + " | ".join(columns) + " |",
        "|---|---|" + "---|" * len(columns),
    ]
    for scenario, model, cell in rows:
        reference = paper.get((scenario, model))
        paper_text = f"{reference:.3f}" if reference is not None else "—"
        if cell is None:
            missing = "no runs (**incomplete**)" if model in PAPER_MODELS else "no runs"
            values = [missing, *[""] * len(LEADING_COLUMNS), paper_text, "0", *[""] * len(PAPER_TABLE_COLUMNS)]
        else:
            n = cell.metrics["mse"].n
            asked = seeds_asked.get((scenario, model), set())
            wanted = len(asked if model in BASELINE_MODELS else asked | table_seeds)
            seeds = f"{n}" if n >= wanted else f"{n} of {wanted} (**incomplete**)"
            values = [_cell(cell.metrics[k], n) for k in (*LEADING_COLUMNS, "mse")] + [paper_text, seeds]
            values += [_cell(cell.metrics[k], n) for k in PAPER_TABLE_COLUMNS]
        lines.append("| " + " | ".join([SCENARIO_LABELS.get(scenario, scenario), model_label(model), *values]) + " |")
    if not any(cell is not None and model in BASELINE_MODELS for _, model, cell in rows):
        lines += ["", NO_BASELINE]
    if notes:
        lines += ["", *notes]
    comparisons = [
        (scenario, paired_ratio(runs, scenario, metric=RATIO_METRIC), paired_ratio(runs, scenario, metric="mse"))
        for scenario in scenarios
    ]
    lines += [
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
    return [*lines, ""]


def _no_nmse(ratio: stats.PairedRatio, standardised: stats.PairedRatio) -> bool:
    """Paired seeds on the standardised MSE but none on nMSE: older results, not a missing model."""
    return ratio.n == 0 and standardised.n > 0


def _verdict(ratio: stats.PairedRatio, standardised: stats.PairedRatio) -> str:
    return NO_NMSE if _no_nmse(ratio, standardised) else stats.verdict(ratio)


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


def _cell(stat: Stat, n_row: int) -> str:
    """A table cell: mean [95 % CI], with its n where that differs from the row's number of seeds."""
    text = stat.format()
    return f"{text} (n = {stat.n})" if stat.mean is not None and stat.n != n_row else text


def _seeds_asked(sweep: Sweep, scenarios, regime: str) -> dict[tuple[str, str], set]:
    """Seeds each (scenario, model) was run with, finished or not, so missing seeds show as incomplete."""
    asked: dict[tuple[str, str], set] = {}
    for job in sweep.unfinished:
        if job.scenario in scenarios and job.regime == regime:
            asked.setdefault((job.scenario, job.model), set()).add(job.seed)
    return asked


def _ablation(rows: list[tuple[str, float | None, Cell]], suffix: str = "") -> list[str]:
    if not rows:
        return []
    columns = [METRICS["nmse"], METRICS["mse"], "seeds", *(METRICS[k] for k in ABLATION_COLUMNS)]
    lines = [
        f"## λ-schedule ablation{suffix}",
        "",
        CELL_NOTE,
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
        lines.append(
            f"| {SCENARIO_LABELS.get(scenario, scenario)} | {schedule} | {lam} | {_cell(m['nmse'], n)} | "
            f"{_cell(m['mse'], n)} | {n} | " + " | ".join(_cell(m[k], n) for k in ABLATION_COLUMNS) + " |"
        )
    if not any(cell.model in BASELINE_MODELS for _, _, cell in rows):
        lines += ["", NO_BASELINE]
    return [*lines, ""]


def _cell_table(cells: list[Cell]) -> list[str]:
    lines = [
        CELL_NOTE,
        "",
        f"| scenario | model | schedule | {METRICS['nmse']} | {METRICS['mse']} | seeds | "
        + " | ".join(METRICS[k] for k in OTHER_RUNS_COLUMNS)
        + " | regime |",
        "|---|---|---|---|---|---|" + "---|" * len(OTHER_RUNS_COLUMNS) + "---|",
    ]
    for c in cells:
        n = c.metrics["mse"].n
        lines.append(
            f"| {c.scenario} | {c.model} | `{c.schedule}` | {_cell(c.metrics['nmse'], n)} | "
            f"{_cell(c.metrics['mse'], n)} | {n} | "
            + " | ".join(_cell(c.metrics[k], n) for k in OTHER_RUNS_COLUMNS)
            + f" | `{c.regime}` |"
        )
    return lines
