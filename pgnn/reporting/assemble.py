"""REPORT.md from its sections: each draws its figures, writes its lines and says which cells it showed.

Paths in the report are relative to the sources' common parent directory (:mod:`pgnn.reporting.paths`),
so a report committed from one machine names no directory of that machine.
"""

from __future__ import annotations

import pathlib

from pgnn.reporting.collect import Sweep
from pgnn.reporting.sections.ablation import Ablation
from pgnn.reporting.sections.base import Scope, Section
from pgnn.reporting.sections.closed_loop_map import ClosedLoopMap
from pgnn.reporting.sections.closed_loop_pairs import ClosedLoopPairs
from pgnn.reporting.sections.completeness import Completeness
from pgnn.reporting.sections.conditions_map import ConditionsMap
from pgnn.reporting.sections.control_authority import ControlAuthority
from pgnn.reporting.sections.data_efficiency import DataEfficiency
from pgnn.reporting.sections.folds import Folds
from pgnn.reporting.sections.models_beyond_penalty import ModelsBeyondPenalty
from pgnn.reporting.sections.one_step_map import OneStepMap
from pgnn.reporting.sections.other_runs import other_runs_markdown
from pgnn.reporting.sections.paper_tables import Table1, Table2
from pgnn.reporting.sections.rollouts import Rollouts
from pgnn.reporting.sections.tip_height import TipHeight
from pgnn.reporting.tables import Cell, group

# once, over every key: closed loop leads (the question a user of a model has; each model, then pairs), then one
# step, control authority, and the paper's question (does the penalty help?)
SWEEP_SECTIONS: tuple[type[Section], ...] = (
    Completeness,
    ClosedLoopMap,
    ClosedLoopPairs,
    OneStepMap,
    ControlAuthority,
    ConditionsMap,
    TipHeight,
)
# once per section key, in key order: runs of different regimes or protocols are never in one table
KEY_SECTIONS: tuple[type[Section], ...] = (
    Table1,
    Table2,
    Ablation,
    Rollouts,
    DataEfficiency,
    Folds,
    ModelsBeyondPenalty,
)


def build_report(sweep: Sweep, sources: list[pathlib.Path], out: pathlib.Path) -> str:
    """Draw every section's figures into ``out`` and return REPORT.md's text.

    The sweep's sections, then each section key's; every cell no section showed as a row (another scenario,
    a model's other λ schedules) under "Other runs"; last, the figures no section shows itself.
    """
    scope = Scope.of(sweep, group(sweep.runs), sources)
    sections = [section(scope) for section in SWEEP_SECTIONS]
    sections += [section(scope.for_key(key)) for key in scope.keys for section in KEY_SECTIONS]
    listed = [name for section in sections for name in section.draw(out)]
    lines = _header(scope)
    shown: set[Cell] = set()
    for section in sections:
        lines += section.markdown()
        shown.update(section.shown())
    lines += other_runs_markdown(scope.cells, shown)
    if listed:
        lines += ["## Figures", "", *[f"![{f}]({f})" for f in listed], ""]
    return "\n".join(lines)


def _header(scope: Scope) -> list[str]:
    lines = ["# pgnn report", "", "Sources: " + ", ".join(f"`{scope.label(s)}`" for s in scope.sources)]
    lines += ["(paths in this report are relative to the sources' common parent directory)", ""]
    regimes = ", ".join(f"`{key.label}`" for key in scope.keys)
    return [*lines, "Contact regime: " + regimes + ' (`regime=`, README "Data").', ""]
