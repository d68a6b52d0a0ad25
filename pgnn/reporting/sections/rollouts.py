"""The "Closed-loop rollouts" section of one section key: each model in MuJoCo's place, over seeds."""

from __future__ import annotations

from pgnn.reporting import statistics as stats
from pgnn.reporting.collect import Run, Sweep
from pgnn.reporting.sections.base import Scope, Section, cell_text
from pgnn.reporting.tables import (
    PAPER_SCHEDULE,
    ROLLOUT_METRICS,
    SCENARIO_LABELS,
    TABLE1_SCENARIOS,
    TABLE2_SCENARIOS,
    Cell,
    main_cell,
    model_label,
    model_sort_key,
)

Row = tuple[str, str, Cell]  # (scenario, row label, cell)


class Rollouts(Section):
    """The cells with rollouts.json, as the tables order them; the runs without one and the command that makes it.

    Its rows do not count as shown: each is a cell of Tables 1/2 or of "Other runs" as well.
    """

    def __init__(self, scope: Scope) -> None:
        super().__init__(scope)
        self.rows = rollout_rows(scope.key_cells)

    def markdown(self) -> list[str]:
        if not self.rows:
            return []
        scope = self.scope
        lines = _explanation(scope.key_runs, scope.heading_suffix)
        for scenario, label, cell in self.rows:
            n = len(cell.rollout_seeds)
            seeds = f"{n}" if n == len(cell.seeds) else f"{n} of {len(cell.seeds)}"
            counts = sorted(set(cell.rollout_trajectories))
            trajectories = f"{counts[0]}" if len(counts) == 1 else f"{counts[0]}–{counts[-1]}"
            values = [seeds, trajectories, *(cell_text(cell.rollouts[k], n) for k in ROLLOUT_METRICS)]
            lines.append("| " + " | ".join([SCENARIO_LABELS.get(scenario, scenario), label, *values]) + " |")
        lines += _without_rollouts(scope.key_runs, scope.sweep, [scope.label(s) for s in scope.sources])
        return [*lines, ""]


def rollout_rows(cells: list[Cell]) -> list[Row]:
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


def _explanation(runs: list[Run], suffix: str) -> list[str]:
    """The heading, what a rollout is (with the runs' own step, threshold and stride) and the table's header."""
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
    return [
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


def _without_rollouts(runs: list[Run], sweep: Sweep, sources: list[str]) -> list[str]:
    """How many runs have no (usable) rollouts.json, of which kinds, and the command that makes them."""
    missing = [r for r in runs if r.rollouts is None]
    if not missing:
        return []
    stale = {s.path.parent for s in sweep.stale_rollouts} & {r.path for r in missing}

    # data-efficiency, other-fold and λ-ablation runs are rarely rolled out (the README's study does not):
    # say how many, so that a table without them does not read as an unfinished study
    def trained_on_less(run: Run) -> bool:
        return run.train_trajectories is not None or run.fold != 0

    subsets = sum(map(trained_on_less, missing))
    other_schedules = sum(not trained_on_less(r) and r.schedule not in ("-", PAPER_SCHEDULE) for r in missing)
    parts = []
    if stale:
        parts.append(f"{len(stale)} of them an out-of-date one, written for an earlier result in the same directory")
    if subsets:
        parts.append(f"{subsets} of them trained on fewer trajectories or on a fold other than 0")
    if other_schedules:
        parts.append(
            f"{other_schedules} of them PGNN with a λ schedule other than the paper's (λ = 50 constant), "
            "as the λ ablation's are"
        )
    because = f" ({'; '.join(parts)})" if parts else ""
    return [
        "",
        f"{len(missing)} of {len(runs)} runs have no rollouts.json{because} and are not in this table; "
        f"make them with `python -m pgnn.rollouts {' '.join(sources)}` (from the sources' common parent "
        "directory), then report again.",
    ]


def _envs_rolled(runs: list[Run]) -> list[dict]:
    """The per-env reports of the runs' rollouts.json files."""
    return [env for r in runs for env in (r.rollouts.get("per_env") or {}).values() if "settings" in env]
