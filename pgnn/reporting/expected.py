"""How many jobs a sweep directory expected: from its multirun.yaml (Hydra's sweeper params and overrides)."""

from __future__ import annotations

import math
import pathlib
import re

from omegaconf import OmegaConf

from pgnn.run_dir import find_job_dirs


def expected_in(multirun_yaml: pathlib.Path) -> int | None:
    """Jobs expected in a sweep directory: its multirun.yaml's count, or every job started there if more.

    A fixed sweep directory (``outputs/study/...``) is launched into by several commands, and each launch
    rewrites multirun.yaml with its own sweep: the jobs the earlier launches started are expected too.
    """
    planned = _expected_jobs(multirun_yaml)
    started = len(find_job_dirs(multirun_yaml.parent))
    return None if planned is None else max(planned, started)


def _expected_jobs(multirun_yaml: pathlib.Path) -> int | None:
    """Number of jobs of a Hydra sweep, from its sweeper params and comma-separated overrides."""
    cfg = OmegaConf.load(multirun_yaml)
    choices: dict[str, int] = {}
    for key, value in (OmegaConf.select(cfg, "hydra.sweeper.params") or {}).items():
        choices[key] = len(_split_choices(str(value)))
    for override in OmegaConf.select(cfg, "hydra.overrides.task") or []:
        key, _, value = str(override).partition("=")
        choices[key.lstrip("+~")] = len(_split_choices(value))
    return math.prod(choices.values()) if choices else None


def _split_choices(value: str) -> list[str]:
    """``a,b,[1,2]`` -> ``['a', 'b', '[1,2]']`` (commas inside brackets or quotes do not split)."""
    if re.match(r"^\w+\(", value):  # range(...), choice(...), ...: one job per element is not knowable here
        return [value]
    parts, depth, current = [], 0, ""
    for ch in value:
        if ch in "[({":
            depth += 1
        elif ch in "])}":
            depth -= 1
        if ch == "," and depth == 0:
            parts.append(current)
            current = ""
        else:
            current += ch
    return [*parts, current]
