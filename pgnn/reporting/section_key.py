"""What a report section is about: the contact regime of its runs' data and the protocol that trained them."""

from __future__ import annotations

import dataclasses
import functools

NO_REGIME = "—"  # the regime of a run whose results.json predates regimes
PAPER_PROTOCOL = "paper"  # conf/protocol/paper.yaml: early stopping with patience 20


@functools.total_ordering
@dataclasses.dataclass(frozen=True)
class SectionKey:
    """A contact regime and a training protocol: runs that differ in either are never averaged together.

    The report names a key by its :attr:`label` (``smooth``; ``smooth, protocol budget`` for a protocol other
    than the paper's), and keys sort as their labels do, so the sections come in the labels' order.
    """

    regime: str = NO_REGIME
    protocol: str = PAPER_PROTOCOL

    @property
    def label(self) -> str:
        """The key as REPORT.md shows it: the regime, with a protocol other than the paper's named."""
        return self.regime if self.protocol == PAPER_PROTOCOL else f"{self.regime}, protocol {self.protocol}"

    @property
    def file_suffix(self) -> str:
        """The key as a file-name part: ``smooth`` -> ``smooth``, ``smooth, protocol budget`` -> ``smooth_budget``."""
        parts = [self.regime] if self.protocol == PAPER_PROTOCOL else [self.regime, self.protocol]
        return "_".join(parts).replace(" ", "_")

    def __lt__(self, other: object) -> bool:
        if not isinstance(other, SectionKey):
            return NotImplemented
        return self.label < other.label
