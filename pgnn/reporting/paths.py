"""Paths as the report writes them: relative to the sources' common parent directory.

So a report committed from one machine names no directory of that machine.
"""

from __future__ import annotations

import os
import pathlib
from collections.abc import Callable


def path_labeller(sources: list[pathlib.Path]) -> Callable[[pathlib.Path], str]:
    """A function that writes a path under ``sources`` relative to their common parent directory.

    The parent of the common directory when that is one of the sources (a single sweep shows
    as ``<sweep dir name>/...``), so every label starts with the name of a source. Paths are
    made absolute lexically (symbolic links are not resolved, as ``rglob`` found them).
    """
    absolute = [os.path.abspath(s) for s in sources]
    base = os.path.commonpath(absolute)
    if base in absolute:
        base = os.path.dirname(base)

    def label(path: pathlib.Path) -> str:
        relative = os.path.relpath(os.path.abspath(path), base)
        return pathlib.Path(relative).as_posix() if not relative.startswith("..") else pathlib.Path(path).name

    return label
