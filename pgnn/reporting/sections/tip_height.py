"""The "Closed loop: one test trajectory per regime" section: the tip's height, MuJoCo's and the models' own."""

from __future__ import annotations

import pathlib

import matplotlib.pyplot as plt
import numpy as np

from pgnn.reporting.collect import Run
from pgnn.reporting.figures import save_figure
from pgnn.reporting.section_key import SectionKey
from pgnn.reporting.sections.base import Scope, Section
from pgnn.reporting.tables import PAPER_SCHEDULE, SCENARIO_LABELS, model_label

FIGURE = "rollout_tip_height.png"
TIP_HEIGHT_SCENARIOS = ("incline", "flat")  # the trajectory shown: the 45° plane's first (contact is made and broken)
TIP_HEIGHT_MODELS = {"ffnn": "#7f7f7f", "pgnn": "#d95f02"}


class TipHeight(Section):
    """One rolled-out test trajectory of FFNN and PGNN per section key, against MuJoCo's, as a figure."""

    def __init__(self, scope: Scope) -> None:
        super().__init__(scope)
        self.examples = tip_height_examples(scope.sweep.runs)

    def draw(self, out: pathlib.Path) -> list[str]:
        if self.examples:
            tip_height_figure(self.examples, out / FIGURE)
        return []

    def markdown(self) -> list[str]:
        if not self.examples:
            return []
        return [
            "## Closed loop: one test trajectory per regime",
            "",
            "The tip's height above the plane when FFNN and PGNN (λ = 50) replace MuJoCo's forward dynamics in "
            'the controller (`python -m pgnn.rollouts`, the "Closed-loop rollouts" tables below), against MuJoCo\'s '
            "own trajectory, on the same test trajectory and seed; heights beyond the axes are drawn at its edge.",
            "",
            f"![tip height]({FIGURE})",
            "",
        ]


def tip_height_examples(runs: list[Run]) -> dict[SectionKey, dict]:
    """Section key -> one rolled-out test trajectory of FFNN and PGNN (the same trajectory, the lowest seed both have).

    Each value: ``{"scenario", "seed", "index", "traces": {model: trace}, "diverged_s": {model: s or None}}``,
    from rollouts.json's per-trajectory ``trace`` (``pgnn.sim.scores.height_trace``).
    """
    examples = {}
    for key in sorted({r.key for r in runs}):
        for scenario in TIP_HEIGHT_SCENARIOS:
            by_model: dict[str, dict] = {}
            for run in runs:
                if run.key != key or run.scenario != scenario or run.rollouts is None:
                    continue
                if run.shared_prior_error is not None:  # FFNN and PGNN as shown in a prior error's sections
                    continue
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
                examples[key] = {
                    "scenario": scenario,
                    "seed": seed,
                    "index": index,
                    "traces": {model: t["trace"] for model, t in chosen.items()},
                    "diverged_s": {model: t.get("time_to_divergence_s") for model, t in chosen.items()},
                }
                break
    return examples


def tip_height_figure(examples: dict[SectionKey, dict], path: pathlib.Path, *, margin_mm: float = 15.0) -> None:
    """Tip height above the plane against time, MuJoCo's and each model's closed loop, one panel per section key.

    A model's curve ends where it diverged (5 cm from MuJoCo's tip; marked x): past that its height says
    nothing about contact. The axis spans MuJoCo's heights with ``margin_mm`` on either side; a model beyond
    it is drawn at the edge.
    """
    # each panel its own time axis: fast's circles last 1 s, the other regimes' 10 s
    fig, axes = plt.subplots(len(examples), 1, figsize=(8.0, 2.3 * len(examples)), squeeze=False)
    for ax, (key, example) in zip(axes[:, 0], examples.items(), strict=True):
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
            f"regime {key.label}: {SCENARIO_LABELS.get(example['scenario'], example['scenario'])}, test trajectory "
            f"{example['index']}, seed {example['seed']}",
            fontsize=8,
        )
        ax.legend(fontsize=7, loc="upper right")
        ax.set_xlabel("time (s)", fontsize=8)
    save_figure(fig, path)
