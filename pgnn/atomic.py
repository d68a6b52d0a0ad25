"""Writing files so that a reader never sees half of one: temporary file, fsync, rename."""

from __future__ import annotations

import json
import os
import pathlib
import uuid


def write_json_atomic(path: pathlib.Path, obj: dict) -> None:
    """Write ``obj`` as JSON to ``path`` through a temporary file and ``os.replace``."""
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        with open(tmp, "w") as f:
            json.dump(obj, f, indent=2, allow_nan=False)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
