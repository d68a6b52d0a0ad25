"""The "Closed-loop comparisons" section: does the penalty, the prior, the wall or the prior's error change what a
controller gets?

Beside the closed-loop map, which shows each model alone: pairs of models rolled out on the same test trajectories,
paired by seed (the same seed trains both), in each (section key, scenario) cell:

- the penalty: FFNN → PGNN, residual → residual_pgnn, contact_force → contact_force_pgnn;
- the structure: FFNN → residual, FFNN → contact_force;
- the wall: residual → residual_wall (the same training, rolled out with the plane rigid below the data);
- the prior's error: a learned prior model at ε = 0 → the same model at the section's ε.

Per pair of seeds: the difference (model − reference) of the diverged fraction and of the median maximum
penetration, and the ratio reference / model of the median tip RMS (> 1: the model tracks closer); mean difference
or geometric-mean ratio over the pairs with its bootstrap CI, Wilcoxon p, Holm's adjustment over the section.
"""

from __future__ import annotations

import dataclasses

from pgnn.reporting import statistics as stats
from pgnn.reporting.collect import Run
from pgnn.reporting.section_key import EXACT_PRIOR, SectionKey
from pgnn.reporting.sections.base import Scope, Section, holm_out_of_reach
from pgnn.reporting.sections.closed_loop_map import rolled_out, run_value
from pgnn.reporting.tables import BASELINE_MODELS, SCENARIO_LABELS, Cell, model_label

# (reference, model, what the pair asks) within one section key
PAIRS = (
    ("ffnn", "pgnn", "penalty"),
    ("residual", "residual_pgnn", "penalty"),
    ("contact_force", "contact_force_pgnn", "penalty"),
    ("ffnn", "residual", "structure"),
    ("ffnn", "contact_force", "structure"),
    ("residual", "residual_wall", "wall"),
)
# metric of closed_loop_map.COLUMNS -> (column heading, short name, paired as a difference (True) or a ratio
# reference / model)
METRICS = {
    "diverged_fraction": ("Δ diverged fraction (model − reference)", "diverged fraction", True),
    "tracking_rms_mm": ("reference / model, median tip RMS", "tip RMS", False),
    "penetration_max_mm": ("Δ median max penetration, mm (model − reference)", "penetration", True),
}
Arm = tuple[SectionKey, str, str]  # (section key, scenario, model)


@dataclasses.dataclass(frozen=True)
class LoopComparison:
    """One pair of arms in one condition: each of :data:`METRICS` paired by seed, and its Holm-adjusted p."""

    reference: Arm
    model: Arm
    question: str  # "penalty", "structure", "wall" or "prior error"
    paired: dict[str, stats.PairedDifference | stats.PairedRatio]
    holm_p: dict[str, float | None] = dataclasses.field(default_factory=dict)

    def resolved(self, metric: str) -> bool:
        """The report's rule (:func:`pgnn.reporting.statistics.is_resolved`) on this comparison alone."""
        return stats.is_resolved(self.paired[metric])

    def resolved_after_holm(self, metric: str) -> bool:
        """Resolved, and still p < alpha after Holm's adjustment for the section's number of comparisons."""
        return stats.is_resolved_after_holm(self.paired[metric], self.holm_p.get(metric))

    def model_lower(self, metric: str) -> bool:
        """Whether the estimate says the model's value is the lower of the two (fewer diverged, closer, shallower)."""
        comparison = self.paired[metric]
        if isinstance(comparison, stats.PairedRatio):
            return comparison.ratio is not None and comparison.ratio > 1
        return comparison.difference is not None and comparison.difference < 0


def arm_pairs(arms: dict[Arm, list[Run]]) -> list[tuple[Arm, Arm, str]]:
    """The (reference, model, question) pairs of :data:`PAIRS` and of prior errors that both have rollouts, in map
    order of the model's arm.

    A pair of two models without a prior is compared once, in the exact prior's section (in another error's
    section both are the same runs again); a prior-error pair leaves out the baselines (one run, no seeds).
    """
    found = []
    for key, scenario, model in arms:
        for reference, paired, question in PAIRS:
            other = (key, scenario, reference)
            if paired == model and other in arms and not _both_shared(arms[other], arms[(key, scenario, model)]):
                found.append((other, (key, scenario, model), question))
        exact = (dataclasses.replace(key, prior_error=EXACT_PRIOR), scenario, model)
        mine = arms[(key, scenario, model)]
        prior = all(r.has_prior and r.shared_prior_error is None for r in mine)
        if key.prior_error != EXACT_PRIOR and prior and model not in BASELINE_MODELS and exact in arms:
            found.append((exact, (key, scenario, model), "prior error"))
    return found


def _both_shared(reference: list[Run], model: list[Run]) -> bool:
    return all(r.shared_prior_error is not None for r in (*reference, *model))


def compare(reference: list[Run], model: list[Run], metric: str) -> stats.PairedDifference | stats.PairedRatio:
    """``metric`` of two arms paired by seed (a seed without a value on either side, or not > 0 for a ratio, is
    left out)."""
    theirs = {r.seed: run_value(r, metric) for r in reference}
    mine = {r.seed: run_value(r, metric) for r in model}
    difference = METRICS[metric][2]
    seeds = [s for s in sorted(set(theirs) & set(mine), key=str) if _usable(theirs[s], difference)]
    seeds = [s for s in seeds if _usable(mine[s], difference)]
    if difference:
        return stats.mean_difference([mine[s] for s in seeds], [theirs[s] for s in seeds])
    return stats.geometric_mean_ratio([theirs[s] for s in seeds], [mine[s] for s in seeds])


def _usable(value: float | None, difference: bool) -> bool:
    return value is not None and (difference or value > 0)


def closed_loop_pairs(runs: list[Run], cells: list[Cell]) -> list[LoopComparison]:
    """Every pair of :func:`arm_pairs`, each metric compared, with Holm's adjustment over the section's tests."""
    arms = {arm: mine for arm, (_, mine) in rolled_out(runs, cells).items()}
    found = []
    for reference, model, question in arm_pairs(arms):
        paired = {m: compare(arms[reference], arms[model], m) for m in METRICS}
        found.append(LoopComparison(reference, model, question, paired))
    holm = stats.holm_adjust_each([{m: c.paired[m].p_value for m in METRICS} for c in found])
    return [dataclasses.replace(c, holm_p=adjusted) for c, adjusted in zip(found, holm, strict=True)]


class ClosedLoopPairs(Section):
    """The comparisons over every section key of the sweep: one row per condition and pair."""

    def __init__(self, scope: Scope) -> None:
        super().__init__(scope)
        self.comparisons = closed_loop_pairs(scope.sweep.runs, scope.cells)

    def markdown(self) -> list[str]:
        return pairs_markdown(self.comparisons)


def pairs_markdown(comparisons: list[LoopComparison]) -> list[str]:
    """The section's lines: the table of every pair, and the count of resolved comparisons (none without pairs)."""
    tested = [(c, m) for c in comparisons for m in METRICS if c.paired[m].p_value is not None]
    if not tested:
        return []
    n_tests, chance = len(tested), stats.ALPHA * len(tested)
    lines = [
        "## Closed-loop comparisons: does the penalty, the prior or the wall change what a controller gets?",
        "",
        "Pairs of models in the same condition (the closed-loop map's rows), paired by seed: the penalty (FFNN → "
        "PGNN, residual → residual_pgnn, contact_force → contact_force_pgnn), the structure (FFNN → residual, FFNN "
        "→ contact_force), the wall (residual → residual_wall: the same training, rolled out with the plane rigid "
        "below the data) and the prior's error (a prior model at prior error 0 → at the row's). Per pair of seeds "
        "the difference model − reference of the diverged fraction and of the median max penetration (mean "
        "difference over pairs), and the ratio reference / model of the median tip RMS (geometric mean; > 1: the "
        "model tracks closer); [95 % percentile bootstrap CI] (pairs), Wilcoxon p. **Bold** with the lower of the "
        f"two named: resolved by the report's rule (CI excludes no change and p < {stats.ALPHA:g}); ‡: still p < "
        f"{stats.ALPHA:g} after Holm's adjustment for the section's {n_tests} comparisons (about {chance:.1f} "
        f"would pass p < {stats.ALPHA:g} by chance if no pair differed). A pair of models without a prior is "
        "compared once, in the exact prior's rows. A trajectory's RMS and penetration run until it diverged, so "
        "where the diverged fractions differ the medians cover different windows: read them beside the diverged "
        "fraction.",
        "",
        "| regime | Environment | reference → model | asks | " + " | ".join(h for h, _, _ in METRICS.values()) + " |",
        "|---|---|---|---|" + "---|" * len(METRICS),
    ]
    for c in comparisons:
        key, scenario, model = c.model
        reference = _arm_label(c.reference, key)
        cells = [_comparison_text(c, m) for m in METRICS]
        where = SCENARIO_LABELS.get(scenario, scenario)
        pair = f"{reference} → {model_label(model)}"
        lines.append(f"| `{key.label}` | {where} | {pair} | {c.question} | " + " | ".join(cells) + " |")
    return [*lines, "", _count_line(tested, n_tests, chance), ""]


def _arm_label(arm: Arm, key: SectionKey) -> str:
    label = model_label(arm[2])
    return label if arm[0] == key else f"{label} (prior error {arm[0].prior_error:g})"


def _comparison_text(comparison: LoopComparison, metric: str) -> str:
    paired = comparison.paired[metric]
    estimate = paired.difference if isinstance(paired, stats.PairedDifference) else paired.ratio
    if estimate is None:
        return "no paired seeds"
    text = f"{stats.format_estimate(estimate, paired.ci, 3)} ({paired.n}), p = {paired.p_value:.2g}"
    if comparison.resolved(metric):
        lower = comparison.model if comparison.model_lower(metric) else comparison.reference
        text = f"**{text} {_arm_label(lower, comparison.model[0])} lower**"
        text += " ‡" if comparison.resolved_after_holm(metric) else ""
    return text


def _count_line(tested: list[tuple[LoopComparison, str]], n_tests: int, chance: float) -> str:
    """How many comparisons are resolved, in all and per metric (which arm is lower), against the chance count."""
    counts = []
    for metric, (_, name, _) in METRICS.items():
        mine = [c for c, m in tested if m == metric and c.resolved(m)]
        lower = sum(c.model_lower(metric) for c in mine)
        counts.append(f"{name} {len(mine)}, {lower} of them with the model lower")
    resolved = sum(c.resolved(m) for c, m in tested)
    after_holm = sum(c.resolved_after_holm(m) for c, m in tested)
    line = (
        f"{resolved} of the {n_tests} comparisons are resolved ({'; '.join(counts)}; {after_holm} after Holm's "
        f"adjustment), where about {chance:.1f} would be by chance alone."
    )
    return line + holm_out_of_reach(max(c.paired[m].n for c, m in tested), n_tests)
