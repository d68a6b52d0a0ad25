"""Turn sweeps into the paper's tables: ``python -m pgnn.report <sweep dir> [<sweep dir> ...]``.

Reads every results.json under the directories and writes REPORT.md, results.csv and
PNG figures into ``--out`` (default: the first directory). The report's path is the
last line printed.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

from pgnn.errors import ConfigError
from pgnn.reporting.collect import collect
from pgnn.reporting.figures import ablation_plots, table_bars
from pgnn.reporting.markdown import (
    CONDITIONS_FIGURE,
    TIP_HEIGHT_FIGURE,
    efficiency_figure,
    regime_file_suffix,
    regimes_of,
    report_markdown,
    results_csv,
)
from pgnn.reporting.study import (
    conditions_heatmap,
    conditions_map,
    efficiency_plot,
    efficiency_series,
    tip_height_examples,
    tip_height_figure,
)
from pgnn.reporting.tables import (
    PAPER_TABLE1,
    PAPER_TABLE2,
    TABLE1_SCENARIOS,
    TABLE2_SCENARIOS,
    ablated_scenarios,
    group,
)


def report(directories: list[pathlib.Path], out: pathlib.Path | None = None) -> pathlib.Path:
    """Write REPORT.md, results.csv and figures; returns the path of REPORT.md."""
    sweep = collect(directories)
    out = out or directories[0]
    out.mkdir(parents=True, exist_ok=True)
    cells = group(sweep.runs)
    figures = []
    entries = conditions_map(sweep.runs, cells)
    if entries:
        conditions_heatmap(entries, out / CONDITIONS_FIGURE)
        figures.append(CONDITIONS_FIGURE)
    examples = tip_height_examples(sweep.runs)
    if examples:
        tip_height_figure(examples, out / TIP_HEIGHT_FIGURE)
        figures.append(TIP_HEIGHT_FIGURE)
    regimes = regimes_of(cells)
    for regime in regimes:  # one set of figures per contact regime, named after it when there are several
        in_regime = [c for c in cells if c.regime == regime]
        suffix, label = (f"_{regime_file_suffix(regime)}", f" (regime {regime})") if len(regimes) > 1 else ("", "")
        series = efficiency_series(cells, sweep.runs, regime)
        if series:
            name = efficiency_figure(regime, len(regimes))
            efficiency_plot(series, "Data efficiency" + label, out / name)
            figures.append(name)
        for name, scenarios, paper, title in (
            ("table1", TABLE1_SCENARIOS, PAPER_TABLE1, "Table 1: test MSE (paper's standardisation)"),
            ("table2", TABLE2_SCENARIOS, PAPER_TABLE2, "Table 2: generalisation to another normal"),
        ):
            if any(c.scenario in scenarios for c in in_regime):
                table_bars(in_regime, scenarios, paper, title + label, out / f"{name}{suffix}.png")
                figures.append(f"{name}{suffix}.png")
        if ablated_scenarios(in_regime):
            figures += [p.name for p in ablation_plots(in_regime, out, suffix=suffix)]
    (out / "results.csv").write_text(results_csv(sweep, directories))
    path = out / "REPORT.md"
    path.write_text(report_markdown(sweep, cells, directories, figures))
    return path


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m pgnn.report", description=__doc__.splitlines()[0])
    parser.add_argument("directories", nargs="+", type=pathlib.Path, help="sweep or run directories")
    parser.add_argument("--out", type=pathlib.Path, default=None, help="where to write (default: first directory)")
    args = parser.parse_args(argv)
    try:
        path = report(args.directories, args.out)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    print(path)


if __name__ == "__main__":
    main()
