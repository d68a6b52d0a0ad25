"""The results format: what ``results.json`` and ``rollouts.json`` hold, their versions, writing and reading.

Writers (``pgnn.training``, ``pgnn.rollouts``) and readers (``pgnn.reporting``, the launcher) both use
these names, so the format has one home. Where the files live inside a run directory is
``pgnn.run_dir``'s business, not this module's.
"""

from __future__ import annotations

import json
import math
import pathlib
from typing import Any

from pgnn.atomic import write_json_atomic

RESULTS_FILE = "results.json"
RESULTS_FORMAT_VERSION = 1  # the results.json format pgnn.training writes and pgnn.reporting reads
ROLLOUTS_FILE = "rollouts.json"  # beside results.json: closed-loop rollouts of the run (python -m pgnn.rollouts)
ROLLOUTS_FORMAT_VERSION = 2  # the rollouts.json format pgnn.rollouts writes and pgnn.reporting reads (2: traces)
OK = "ok"  # results.json "status" of a finished run


def json_safe(obj: Any) -> Any:
    """NaN/inf -> None (strict JSON), recursively; dict keys as strings."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    return obj


def write_results(path: pathlib.Path, results: dict) -> dict:
    """Write ``results`` (made JSON-safe) atomically to ``path``; returns what was written."""
    safe = json_safe(results)
    write_json_atomic(path, safe)
    return safe


def load_json(path: pathlib.Path) -> dict | None:
    """The JSON object in ``path``, or None when it is missing, unreadable or not an object."""
    try:
        obj = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return obj if isinstance(obj, dict) else None


def check_results(results: dict) -> None:
    """Raise ``ValueError`` unless ``results`` is a finished run's results.json in the format this pgnn reads."""
    version = results.get("format_version")
    if version != RESULTS_FORMAT_VERSION:
        raise ValueError(
            f"written by another pgnn version (results format {version!r}; this pgnn reads "
            f"{RESULTS_FORMAT_VERSION}): re-run that job or report it with the pgnn that wrote it"
        )
    if results.get("status") != OK or "test" not in results:
        raise ValueError(f"status {results.get('status')!r}")


def is_finished(results: dict | None, config_hash: str) -> bool:
    """Whether ``results`` is a finished run of the config with ``config_hash``, in this pgnn's format."""
    return (
        results is not None
        and results.get("config_hash") == config_hash
        and results.get("format_version") == RESULTS_FORMAT_VERSION
        and results.get("status") == OK
    )


def rollouts_problem(rollouts: dict | None, results: dict) -> str | None:
    """Why ``rollouts`` (a rollouts.json's content) does not belong to ``results``; None when it does.

    It belongs when it was written for the same checkpoint and config hash (a job re-run into the same
    directory leaves the rollouts of its earlier result behind) in the format this pgnn reads.
    """
    if not isinstance(rollouts, dict) or rollouts.get("format_version") != ROLLOUTS_FORMAT_VERSION:
        version = rollouts.get("format_version") if isinstance(rollouts, dict) else None
        return f"rollouts format {version!r}; this pgnn reads {ROLLOUTS_FORMAT_VERSION}"
    if not isinstance(rollouts.get("mean"), dict):
        return "no mean metrics"
    if rollouts.get("checkpoint") != (results.get("checkpoint") or "") or rollouts.get("config_hash") != results.get(
        "config_hash"
    ):
        return "written for an earlier result in this directory (another checkpoint or config)"
    return None
