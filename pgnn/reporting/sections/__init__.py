"""One module per section of REPORT.md, each a :class:`pgnn.reporting.sections.base.Section`; the order is
:mod:`pgnn.reporting.assemble`'s."""
