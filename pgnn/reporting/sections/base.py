"""What every report section has: the runs it may read (a :class:`Scope`), the :class:`Section` interface, and the
cell text the tables share."""

from __future__ import annotations

import dataclasses
import functools
import pathlib
from collections.abc import Callable

from pgnn.reporting import statistics as stats
from pgnn.reporting.collect import Run, Sweep
from pgnn.reporting.paths import path_labeller
from pgnn.reporting.section_key import SectionKey
from pgnn.reporting.tables import BASELINE_MODELS, Cell, Stat

CELL_NOTE = (
    f"Each cell: mean over seeds [95 % CI of the mean: percentile bootstrap, {stats.N_RESAMPLES:,} resamples]; "
    "a single seed shows its value alone; (n = k) where a metric is missing for some of the row's seeds "
    "(— where it is missing for all: results written before that metric was recorded). "
    "With few seeds the bootstrap interval is narrow (with 3 it is the seeds' range)."
)
# Said above a table that shows any of tables.HEADLINE_COLUMNS / MODEL_COLUMNS (results that record them).
HEADLINE_NOTE = (
    "nMSE pooled, the headline one-step metric: the MSE of q̈ summed over the joints divided by the test set's "
    "q̈ variance summed over the joints (Σ_j MSE_j / Σ_j Var_j; always predicting the test mean scores 1). Tip acc. "
    "RMS: the RMS of the tip's acceleration error implied by the q̈ error, in m/s² (normal: its component along "
    "the contact normal, over the in-contact samples). ∂q̈/∂τ error: the median over test states of "
    "‖∂q̈̂/∂τ − ∂q̈/∂τ‖_F / ‖∂q̈/∂τ‖_F against MuJoCo's own (contact included): 0 is MuJoCo's, 1 a model that "
    "ignores τ. Off-path nMSE: the error on test states moved off the recorded path, labelled by MuJoCo "
    '(docs/training.md "Control metrics" gives the sizes). The per-joint nMSE is kept, but does not rank models: '
    "on the flat plane one joint's q̈ barely varies (variance ~1e-12 (rad/s²)² for joint 7), so the per-joint "
    "mean is ruled by the error on that joint alone."
)
NO_BASELINE = (
    "No baseline was run for this table (none of "
    + ", ".join(f"`model={m}`" for m in BASELINE_MODELS)
    + "): there is no reference predictor to read the learned models against."
)


@dataclasses.dataclass(frozen=True)
class Scope:
    """What a section reads: the sweep, its cells and sources, and the section key it is about.

    ``key`` None: a section of the whole sweep (completeness, the conditions map, ...); otherwise one of
    ``keys``, and the section reads that key's cells and runs alone.
    """

    sweep: Sweep
    cells: list[Cell]
    sources: list[pathlib.Path]
    keys: list[SectionKey]  # every section key of the report, in order
    key: SectionKey | None = None

    @classmethod
    def of(cls, sweep: Sweep, cells: list[Cell], sources: list[pathlib.Path]) -> Scope:
        """The whole sweep's scope."""
        return cls(sweep, cells, sources, sorted({c.key for c in cells}))

    def for_key(self, key: SectionKey) -> Scope:
        """The scope of one section key."""
        return dataclasses.replace(self, key=key)

    @functools.cached_property
    def label(self) -> Callable[[pathlib.Path], str]:
        """A path as the report writes it (relative to the sources' common parent)."""
        return path_labeller(self.sources)

    @functools.cached_property
    def key_cells(self) -> list[Cell]:
        """The cells of :attr:`key`."""
        return [c for c in self.cells if c.key == self.key]

    @functools.cached_property
    def key_runs(self) -> list[Run]:
        """The runs of :attr:`key`."""
        return [r for r in self.sweep.runs if r.key == self.key]

    @property
    def heading_suffix(self) -> str:
        """What a section's heading adds for its key, when the report has several: `` (regime `smooth`)``."""
        return f" (regime `{self.key.label}`)" if len(self.keys) > 1 else ""

    @property
    def title_suffix(self) -> str:
        """What a figure's title adds for its key, when the report has several: `` (regime smooth)``."""
        return f" (regime {self.key.label})" if len(self.keys) > 1 else ""

    @property
    def file_suffix(self) -> str:
        """What a figure's file name adds for its key, when the report has several: ``_smooth_budget``."""
        return f"_{self.key.file_suffix}" if len(self.keys) > 1 else ""


class Section:
    """One section of REPORT.md, made from a :class:`Scope`: a section picks its runs and cells from the scope
    when it is made, and says what it drew, what it writes and which cells it showed.

    Subclasses write :meth:`markdown`; a section without figures or without rows of cells keeps the defaults.
    """

    def __init__(self, scope: Scope) -> None:
        self.scope = scope

    def draw(self, out: pathlib.Path) -> list[str]:
        """Draw the section's figures into ``out``; the file names of those its markdown does not show.

        The report lists those under "Figures" at its end.
        """
        return []

    def markdown(self) -> list[str]:
        """The section's lines (none where it has nothing to show)."""
        raise NotImplementedError

    def shown(self) -> list[Cell]:
        """The cells shown as rows of the section's tables (the report lists every other cell under "Other runs")."""
        return []


def cell_text(stat: Stat, n_row: int) -> str:
    """A table cell: mean [95 % CI], with its n where that differs from the row's number of seeds."""
    text = stat.format()
    return f"{text} (n = {stat.n})" if stat.mean is not None and stat.n != n_row else text


def holm_out_of_reach(most_pairs: int, n_tests: int) -> str:
    """The sentence a count of resolved comparisons ends with when no comparison can pass Holm's adjustment for
    ``n_tests`` with at most ``most_pairs`` pairs (the exact test's smallest p times ``n_tests`` is >= alpha); ""
    otherwise."""
    smallest = stats.smallest_p_value(most_pairs)
    if smallest * n_tests < stats.ALPHA:
        return ""
    return (
        f" With {most_pairs} pairs the exact test's smallest p is {smallest:.3g}, so after Holm's adjustment for "
        f"{n_tests} comparisons none can reach p < {stats.ALPHA:g}: ‡ is out of reach at this size."
    )
