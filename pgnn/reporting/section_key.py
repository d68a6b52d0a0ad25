"""What a report section is about: the contact regime of its runs' data, the protocol that trained them, the
excitation of the data and the error of the models' rigid-body prior."""

from __future__ import annotations

import dataclasses
import functools

NO_REGIME = "—"  # the regime of a run whose results.json predates regimes
PAPER_PROTOCOL = "paper"  # conf/protocol/paper.yaml: early stopping with patience 20
NO_EXCITATION = "none"  # `excitation=none`: the controller's torque alone (also a run that predates excitation)
EXACT_PRIOR = 0.0  # `model.prior.error=0`: MuJoCo's own model (also a model without a prior, or before it was recorded)


@functools.total_ordering
@dataclasses.dataclass(frozen=True)
class SectionKey:
    """A contact regime, a training protocol, the data's excitation and the prior's error: runs that differ in
    any are never averaged together.

    The report names a key by its :attr:`label` (``smooth``; each setting other than the default named after it:
    ``smooth, protocol budget, excitation dither, prior error 0.1``), and keys sort as their labels do, so the
    sections come in the labels' order. With every setting at its default the label is the regime alone, as it
    was before excitation and prior errors were recorded.
    """

    regime: str = NO_REGIME
    protocol: str = PAPER_PROTOCOL
    excitation: str = NO_EXCITATION
    prior_error: float = EXACT_PRIOR

    @property
    def _qualifiers(self) -> list[tuple[str, str]]:
        """(name, value) of each setting other than its default, in label order."""
        found = [("protocol", self.protocol)] if self.protocol != PAPER_PROTOCOL else []
        found += [("excitation", self.excitation)] if self.excitation != NO_EXCITATION else []
        found += [("prior error", f"{self.prior_error:g}")] if self.prior_error != EXACT_PRIOR else []
        return found

    @property
    def label(self) -> str:
        """The key as REPORT.md shows it: the regime, with each setting other than its default named."""
        return ", ".join([self.regime, *(f"{name} {value}" for name, value in self._qualifiers)])

    @property
    def file_suffix(self) -> str:
        """The key as a file-name part: ``smooth`` -> ``smooth``, ``smooth, protocol budget`` -> ``smooth_budget``,
        ``smooth, excitation dither, prior error 0.1`` -> ``smooth_dither_prior0.1``."""
        parts = [self.regime]
        parts += [f"prior{value}" if name == "prior error" else value for name, value in self._qualifiers]
        return "_".join(parts).replace(" ", "_")

    def __lt__(self, other: object) -> bool:
        if not isinstance(other, SectionKey):
            return NotImplemented
        return self.label < other.label
