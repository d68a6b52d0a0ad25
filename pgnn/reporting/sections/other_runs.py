"""The "Other runs" section: every cell no other section showed as a row (other scenarios, other λ schedules)."""

from __future__ import annotations

from collections.abc import Collection

from pgnn.reporting.sections.base import CELL_NOTE, HEADLINE_NOTE, cell_text
from pgnn.reporting.tables import HEADLINE_COLUMNS, METRICS, OTHER_RUNS_COLUMNS, Cell, model_sort_key, recorded


def other_runs_markdown(cells: list[Cell], shown: Collection[Cell]) -> list[str]:
    """The section's lines: the ``cells`` not in ``shown``, by section key, scenario, model and schedule."""
    other = sorted(
        (c for c in cells if c not in shown),
        key=lambda c: (c.key, c.scenario, model_sort_key(c.model), c.schedule),
    )
    if not other:
        return []
    headline = recorded(other, HEADLINE_COLUMNS)
    leading = (*headline, "nmse", "mse")  # before the seeds
    lines = [
        "## Other runs",
        "",
        HEADLINE_NOTE + " " + CELL_NOTE if headline else CELL_NOTE,
        "",
        "| scenario | model | schedule | "
        + " | ".join(METRICS[k] for k in leading)
        + " | seeds | "
        + " | ".join(METRICS[k] for k in OTHER_RUNS_COLUMNS)
        + " | regime |",
        "|---|---|---|" + "---|" * len(leading) + "---|" + "---|" * len(OTHER_RUNS_COLUMNS) + "---|",
    ]
    for c in other:
        n = c.metrics["mse"].n
        lines.append(
            f"| {c.scenario} | {c.model} | `{c.schedule}` | "
            + " | ".join(cell_text(c.metrics[k], n) for k in leading)
            + f" | {n} | "
            + " | ".join(cell_text(c.metrics[k], n) for k in OTHER_RUNS_COLUMNS)
            + f" | `{c.key.label}` |"
        )
    return [*lines, ""]
