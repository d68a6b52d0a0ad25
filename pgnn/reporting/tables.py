"""Aggregating runs into the paper's tables: mean and 95 % CI over seeds, paired FFNN/PGNN ratios."""

from __future__ import annotations

import dataclasses
import statistics
from collections import defaultdict

from pgnn.reporting import statistics as stats
from pgnn.reporting.collect import Run
from pgnn.reporting.section_key import SectionKey

# Average test MSE from the paper (standardised with the training environment's statistics), (scenario, model) -> value.
PAPER_TABLE1 = {
    ("flat", "ffnn"): 1.744,
    ("flat", "pgnn"): 0.221,
    ("incline", "ffnn"): 4.880,
    ("incline", "pgnn"): 0.274,
    ("all", "ffnn"): 2.658,
    ("all", "pgnn"): 1.406,
}
PAPER_TABLE2 = {
    ("flat_to_incline", "ffnn"): 5.633,
    ("flat_to_incline", "pgnn"): 1.318,
    ("incline_to_flat", "ffnn"): 2.497,
    ("incline_to_flat", "pgnn"): 0.529,
}
TABLE1_SCENARIOS = ("flat", "incline", "all")
TABLE2_SCENARIOS = ("flat_to_incline", "incline_to_flat")
SCENARIO_LABELS = {
    "flat": "Flat plane",
    "incline": "45° plane",
    "all": "All data",
    "flat_to_incline": "Flat → 45°",
    "incline_to_flat": "45° → flat",
    "flat_radius": "Flat, largest radius",
    "incline_radius": "45°, largest radius",
}
# Test metrics aggregated over seeds (keys of results.json's "test") and their column headings. A key
# added here is aggregated for every cell; runs whose results.json lack it count as missing values
# (the cell shows "—", or its smaller n). The tables below pick their columns from these keys.
METRICS = {
    "nmse_pooled": "nMSE pooled",
    "tip_acc_rms": "tip acc. RMS (m/s²)",
    "tau_jacobian_error": "∂q̈/∂τ error",
    "tau_jacobian_error_contact": "∂q̈/∂τ error, contact",
    "off_path_nmse": "off-path nMSE",
    "tip_acc_normal_rms": "tip normal acc. RMS, contact (m/s²)",
    "nmse": "nMSE",
    "mse_phys": "MSE phys (rad²/s⁴)",
    "mse": "MSE (paper's standardisation)",
    "mse_contact": "MSE contact",
    "mse_free": "MSE free",
    "violation_rate": "violation rate",
    "violation_rate_true": "violation rate (truth)",
    "violation_mean": "mean violation",
}
# Tables 1 and 2: nMSE and the physical MSE lead; the paper's standardised MSE ("mse") sits beside the
# paper's value (the paper's numbers are standardised MSEs), then the seeds and these columns.
LEADING_COLUMNS = ("nmse", "mse_phys")
# The one-step metrics that lead every table where nMSE is shown (nMSE pooled over the joints, the tip's
# acceleration error), and those of a model's use in control, after the seeds where models are compared. A
# table shows each only when one of its cells has it (:func:`recorded`): results written before they were
# recorded have none, and their tables read as before.
HEADLINE_COLUMNS = ("nmse_pooled", "tip_acc_rms")
MODEL_COLUMNS = ("tau_jacobian_error", "off_path_nmse", "tip_acc_normal_rms")
PAPER_TABLE_COLUMNS = ("mse_contact", "mse_free", "violation_rate", "violation_rate_true")  # after seeds
ABLATION_COLUMNS = ("violation_rate", "mse_contact", "mse_free")
OTHER_RUNS_COLUMNS = ("violation_rate",)
RATIO_METRIC = "nmse"  # the paired FFNN / PGNN comparison and its verdict

# Closed-loop rollouts (rollouts.json "mean", per run: averaged over its test trajectories), aggregated over
# seeds like METRICS, and their column headings. Open-loop errors are "open_loop_q_rms_rad.<steps>", at the
# command's fixed horizons (pgnn.sim.harness.OPEN_LOOP_HORIZONS).
ROLLOUT_HORIZONS = (1, 10, 100)
ROLLOUT_METRICS = {
    "tracking_rms_mm": "tip tracking RMS (mm)",
    "penetration_max_mm": "max penetration (mm)",
    "reference_penetration_max_mm": "max penetration, MuJoCo (mm)",
    "penetration_integral_mm_s": "penetration integral (mm·s)",
    "reference_penetration_integral_mm_s": "penetration integral, MuJoCo (mm·s)",
    "diverged_fraction": "diverged fraction",
    **{f"open_loop_q_rms_rad.{n}": f"open-loop q RMS, {n} step{'s' if n != 1 else ''} (rad)" for n in ROLLOUT_HORIZONS},
}

# Reference predictors (``model=`` of results.json), shown beside FFNN and PGNN under their own names.
BASELINE_MODELS = ("constant", "linear", "rigid_body")
PAPER_MODELS = ("ffnn", "pgnn")
# Row order within an environment; any other model (a penalty variant, a new model) follows alphabetically.
MODEL_ORDER = (*BASELINE_MODELS, *PAPER_MODELS)


def model_sort_key(model: str) -> tuple[int, str]:
    """Sort key of a model name: :data:`MODEL_ORDER` first, in that order, then the rest alphabetically."""
    return (MODEL_ORDER.index(model) if model in MODEL_ORDER else len(MODEL_ORDER), model)


def model_label(model: str) -> str:
    """``FFNN``, ``PGNN (second-order)``, ``linear (baseline)``, or any other model name as it is."""
    head, space, rest = model.partition(" ")
    if head in PAPER_MODELS:
        return head.upper() + space + rest
    return f"{model} (baseline)" if model in BASELINE_MODELS else model


def table_models(cells: list[Cell], scenarios) -> list[str]:
    """The models of a table's rows: FFNN and PGNN always (the paper's), every other model run in ``scenarios``."""
    found = {c.model for c in cells if c.scenario in scenarios} | set(PAPER_MODELS)
    return sorted(found, key=model_sort_key)


@dataclasses.dataclass(frozen=True)
class Stat:
    """One metric over seeds: mean, sample standard deviation (ddof = 1; 0 for one value), n, 95 % CI.

    ``ci`` is the percentile bootstrap CI of the mean (:func:`pgnn.reporting.statistics.bootstrap_mean_ci`);
    None for fewer than two values.
    """

    mean: float | None
    std: float | None
    n: int
    ci: stats.Interval | None = None

    @classmethod
    def of(cls, values: list[float | None]) -> Stat:
        """The statistics of ``values``, missing values (None) left out."""
        values = [v for v in values if v is not None]
        if not values:
            return cls(None, None, 0)
        std = statistics.stdev(values) if len(values) > 1 else 0.0
        return cls(statistics.fmean(values), std, len(values), stats.bootstrap_mean_ci(values))

    def format(self, digits: int = 4) -> str:
        """``mean [low, high]`` (the 95 % CI), ``digits`` significant digits for the mean; one value alone.

        A single value has no interval: ``[x, x]`` would claim a spread of zero where none was measured.
        """
        return stats.format_estimate(self.mean, self.ci, digits)


@dataclasses.dataclass(frozen=True, eq=False)  # compared by identity: a report's cells are distinct groups
class Cell:
    """One (section key, scenario, model, λ schedule) group of runs."""

    scenario: str
    model: str
    schedule: str
    seeds: list[int | None]
    metrics: dict[str, Stat]
    key: SectionKey  # the regime and protocol of its runs
    rollout_seeds: list[int | None] = dataclasses.field(default_factory=list)  # the runs with rollouts.json
    rollouts: dict[str, Stat] = dataclasses.field(default_factory=dict)  # ROLLOUT_METRICS over those runs
    rollout_trajectories: list[int] = dataclasses.field(default_factory=list)  # test trajectories of each
    base_scenario: str = ""  # the scenario without its qualifiers (Run.base_scenario); "" = scenario
    train_trajectories: int | None = None  # data.train_trajectories of its runs; None: all
    split_seed: int | None = 0  # data.split_seed (the fold) of its runs


def recorded(cells: list[Cell | None], metrics: tuple[str, ...]) -> tuple[str, ...]:
    """The ``metrics`` (keys of :data:`METRICS`) that some cell of ``cells`` has a value of, in their order."""
    return tuple(m for m in metrics if any(c is not None and c.metrics[m].n > 0 for c in cells))


def rollout_value(run: Run, key: str) -> float | None:
    """One of :data:`ROLLOUT_METRICS` of a run (None without rollouts, or where the metric is undefined)."""
    value = (run.rollouts or {}).get("mean")
    for part in key.split("."):
        value = value.get(part) if isinstance(value, dict) else None
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) else None


def group(runs: list[Run]) -> list[Cell]:
    """Runs grouped by section key, scenario, model and λ schedule, with every metric aggregated over seeds.

    Runs of different regimes or protocols are never averaged together: their data or training rule differ.
    """
    groups: dict[tuple[SectionKey, str, str, str], list[Run]] = defaultdict(list)
    for run in runs:
        groups[(run.key, run.scenario, run.model, run.schedule)].append(run)
    cells = []
    for (key, scenario, model, schedule), members in sorted(groups.items()):
        members.sort(key=lambda r: (r.seed is None, r.seed))
        metrics = {m: Stat.of([r.results["test"].get(m) for r in members]) for m in METRICS}
        rolled = [r for r in members if r.rollouts is not None]
        cells.append(
            Cell(
                scenario,
                model,
                schedule,
                [r.seed for r in members],
                metrics,
                key,
                rollout_seeds=[r.seed for r in rolled],
                rollouts={k: Stat.of([rollout_value(r, k) for r in rolled]) for k in ROLLOUT_METRICS} if rolled else {},
                rollout_trajectories=[int(r.rollouts.get("n_trajectories") or 0) for r in rolled],
                base_scenario=members[0].base_scenario,
                train_trajectories=members[0].train_trajectories,
                split_seed=members[0].results.get("split_seed"),
            )
        )
    return cells


def ffnn_over_pgnn(
    runs: list[Run], scenario: str, pgnn_schedule: str | None = None, *, metric: str = "mse"
) -> stats.PairedRatio:
    """FFNN / PGNN of a test metric, paired by seed: geometric mean, bootstrap CI and Wilcoxon p.

    Pairs are the seeds both models finished in ``scenario`` (give ``runs`` of one contact
    regime and protocol); a seed where either value is missing or not > 0 has no ratio and is left out.
    ``pgnn_schedule`` picks one PGNN schedule when a sweep has several; by default the
    paper's (constant λ = 50) when present, else the most common one for the scenario.
    See :func:`pgnn.reporting.statistics.geometric_mean_ratio` for why the mean is geometric.
    """
    ffnn = [r for r in runs if r.scenario == scenario and r.model == "ffnn"]
    pgnn_runs = [r for r in runs if r.scenario == scenario and r.model == "pgnn"]
    if pgnn_schedule is None and pgnn_runs:
        schedules = [r.schedule for r in pgnn_runs]
        pgnn_schedule = PAPER_SCHEDULE if PAPER_SCHEDULE in schedules else max(set(schedules), key=schedules.count)
    return paired_by_seed(ffnn, [r for r in pgnn_runs if r.schedule == pgnn_schedule], metric=metric)


def paired_by_seed(numerator: list[Run], denominator: list[Run], *, metric: str) -> stats.PairedRatio:
    """``numerator`` / ``denominator`` runs' test ``metric``, paired by seed (give each one cell's runs).

    A seed where either value is missing or not > 0 has no ratio and is left out.
    """
    top = {r.seed: r.results["test"].get(metric) for r in numerator}
    bottom = {r.seed: r.results["test"].get(metric) for r in denominator}
    seeds = [s for s in sorted(set(top) & set(bottom), key=str) if _positive(top[s]) and _positive(bottom[s])]
    return stats.geometric_mean_ratio([top[s] for s in seeds], [bottom[s] for s in seeds])


def _positive(value: float | None) -> bool:
    return value is not None and value > 0


PAPER_SCHEDULE = "constant(value=50.0)"  # the paper's PGNN: λ = 50 for all epochs


def main_cell(cells: list[Cell], scenario: str, model: str) -> Cell | None:
    """The cell of a table row: the paper's λ schedule for PGNN when present, else the one with most seeds."""
    matching = [c for c in cells if c.scenario == scenario and c.model == model]
    paper = [c for c in matching if c.schedule == PAPER_SCHEDULE]
    if paper:
        return paper[0]
    return max(matching, key=lambda c: len(c.seeds)) if matching else None


def ablated_scenarios(cells: list[Cell]) -> list[str]:
    """Scenarios run with more than one PGNN λ schedule: the λ ablation's."""
    schedules: dict[str, set[str]] = defaultdict(set)
    for cell in cells:
        if cell.model == "pgnn":
            schedules[cell.scenario].add(cell.schedule)
    return sorted(scenario for scenario, found in schedules.items() if len(found) > 1)
