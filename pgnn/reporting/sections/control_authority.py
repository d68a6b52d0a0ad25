"""The "Control authority" section: how well each model knows what the torque does, per condition.

After the one-step map, on the same cells (:func:`pgnn.reporting.sections.one_step_map.map_cells`): the
∂q̈/∂τ error against MuJoCo's own (``tau_jacobian_error``) and the error off the recorded path
(``off_path_nmse``), each beside the constant predictor's (which ignores τ: ∂q̈/∂τ error 1) and rigid_body's.
A model whose ∂q̈/∂τ is wrong gives a controller corrections that do not act as it computed them.
"""

from __future__ import annotations

from pgnn.reporting.sections.base import Scope, Section, cell_text
from pgnn.reporting.sections.one_step_map import map_cells
from pgnn.reporting.tables import METRICS, SCENARIO_LABELS, Cell, model_label

COLUMNS = ("tau_jacobian_error", "tau_jacobian_error_contact", "off_path_nmse")


class ControlAuthority(Section):
    """One row per condition and model that recorded any of :data:`COLUMNS`."""

    def __init__(self, scope: Scope) -> None:
        super().__init__(scope)
        self.cells = map_cells(scope.sweep.runs, scope.cells)

    def markdown(self) -> list[str]:
        return control_authority_markdown(self.cells)


def control_authority_markdown(cells: list[Cell]) -> list[str]:
    """The section's lines (none where no cell recorded the columns)."""
    columns = [m for m in COLUMNS if any(c.metrics[m].n > 0 for c in cells)]
    rows = [c for c in cells if any(c.metrics[m].n > 0 for m in columns)]
    if not rows:
        return []
    lines = [
        "## Control authority: does the model know what the torque does?",
        "",
        "∂q̈/∂τ error: the median over 256 test states per environment of ‖∂q̈̂/∂τ − ∂q̈/∂τ‖_F / ‖∂q̈/∂τ‖_F, "
        "the truth by finite differences of MuJoCo's forward dynamics with contact: 0 is MuJoCo's own, 1 a model "
        "that ignores τ (the constant predictor). Off-path nMSE: nMSE pooled on test states moved off the "
        'recorded path, labelled by MuJoCo (docs/training.md "Control metrics"). Each cell: mean over seeds '
        "[95 % CI]. The median mixes in-contact and free states: where most test states are free (the 45° "
        "plane), a model whose prior is exact scores near 0 whatever its contact part does; ∂q̈/∂τ error, "
        "contact, is the median over the in-contact states alone (— for runs that predate it). Rows as in the "
        "one-step map.",
        "",
        "| regime | Environment | Model | seeds | " + " | ".join(METRICS[m] for m in columns) + " |",
        "|---|---|---|---|" + "---|" * len(columns),
    ]
    for cell in rows:
        n = len(cell.seeds)
        values = [cell_text(cell.metrics[m], n) for m in columns]
        scenario = SCENARIO_LABELS.get(cell.scenario, cell.scenario)
        lines.append(
            f"| `{cell.key.label}` | {scenario} | {model_label(cell.model)} | {n} | " + " | ".join(values) + " |"
        )
    return [*lines, ""]
