"""What a directory holds, to compare before and after."""

from __future__ import annotations

import pathlib


def snapshot(root: pathlib.Path) -> dict[str, tuple[int, bytes]]:
    """Every file under ``root`` (relative path) -> (mtime in ns, content)."""
    return {str(p.relative_to(root)): (p.stat().st_mtime_ns, p.read_bytes()) for p in root.rglob("*") if p.is_file()}


def leaves_nothing(root: pathlib.Path) -> bool:
    """``root`` is missing or holds nothing but the lock directory."""
    return not root.exists() or not [p for p in root.iterdir() if not p.name.startswith(".locks")]
