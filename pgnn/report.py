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
from pgnn.reporting.assemble import build_report
from pgnn.reporting.collect import collect
from pgnn.reporting.results_csv import results_csv


def report(directories: list[pathlib.Path], out: pathlib.Path | None = None) -> pathlib.Path:
    """Write REPORT.md, results.csv and figures; returns the path of REPORT.md."""
    sweep = collect(directories)
    out = out or directories[0]
    out.mkdir(parents=True, exist_ok=True)
    text = build_report(sweep, directories, out)  # draws the figures
    (out / "results.csv").write_text(results_csv(sweep, directories))
    path = out / "REPORT.md"
    path.write_text(text)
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
