"""Which model errors a cell tolerates: ``python -m pgnn.sensitivity [training overrides] [sensitivity.*=...]``.

MuJoCo's own closed loop, contact included, with its friction, its robot's inertia or its q̈ wrong
by a known amount (``pgnn.sim.sensitivity``), rolled out on the test trajectories of every test env
of the training config's scenario, in the same harness and scores as ``python -m pgnn.rollouts``.
It trains nothing: the cell is given by the same overrides as a training command (``experiment``,
``regime``, ``scenario``, ``excitation``, ``data.*``), and a missing dataset is generated.

Writes ``sensitivity.json`` (every trajectory's scores) and ``sensitivity.md`` (the table printed)
to the run directory, ``outputs/sensitivity/regime=…,excitation=…,scenario=…/`` by default.
"""

from __future__ import annotations

import json
import logging
import pathlib
import sys

import hydra
import numpy as np
from omegaconf import DictConfig

from pgnn.errors import ConfigError, MenagerieUnavailable
from pgnn.results import json_safe
from pgnn.sim import build_scene
from pgnn.sim.sensitivity import perturbations, sensitivity
from pgnn.training.build import build_datamodule

log = logging.getLogger(__name__)


def run(cfg: DictConfig) -> dict:
    """The cell (regime, excitation, scenario, dataset hashes) and, by test env, its perturbation grid's rows
    (``pgnn.sim.sensitivity.sensitivity``)."""
    s = cfg.sensitivity
    try:
        grid = perturbations(friction=s.friction, inertia=s.inertia, noise=s.noise, seeds=s.seeds)
    except ValueError as err:
        raise ConfigError(f"sensitivity: {err}") from None
    if s.trajectories is not None and int(s.trajectories) < 1:
        raise ConfigError(f"sensitivity.trajectories = {s.trajectories}: must be ≥ 1 or null (all)")
    datamodule = build_datamodule(cfg)
    datamodule.setup("fit")
    out = {}
    for env in cfg.scenario.test:
        test = [int(i) for i in datamodule.splits[env].test]
        chosen = test if s.trajectories is None else test[: int(s.trajectories)]
        env_cfg = datamodule.envs[env]
        log.info("%s: %d perturbations × %d test trajectories", env, len(grid), len(chosen))
        rows = sensitivity(
            env_cfg=env_cfg,
            arrays=datamodule.datasets[env].arrays,
            trajectories=chosen,
            grid=grid,
            scene=build_scene(env_cfg),
        )
        out[env] = {"trajectories": chosen, "rows": rows}
    cell = {"regime": cfg.regime.regime, "excitation": cfg.excitation.name, "scenario": cfg.scenario.name}
    return {**cell, "dataset_hashes": datamodule.hashes, "envs": out}


def table(results: dict) -> str:
    """A markdown table per env, a row per perturbation kind and size with its seeds pooled: trajectories
    diverged (of all seeds' trajectories, and which), the median tip RMS and depth beyond MuJoCo over them."""
    cell = ", ".join(f"{k} {results[k]}" for k in ("regime", "excitation", "scenario"))
    lines = [f"## MuJoCo with wrong physics: {cell}", ""]
    for env, result in results["envs"].items():
        lines += [
            f"### {env} (test trajectories {', '.join(str(i) for i in result['trajectories'])})",
            "",
            "| perturbation | size | seeds | diverged | diverged trajectories | median tip RMS (mm) | "
            "median depth beyond MuJoCo (mm) |",
            "|---|---|---|---|---|---|---|",
        ]
        pooled: dict[tuple[str, float], list[dict]] = {}
        for row in result["rows"]:
            pooled.setdefault((row["kind"], row["size"]), []).append(row)
        for (kind, size), rows in pooled.items():
            per = [t for row in rows for t in row["trajectories"]]
            diverged = [t["index"] for t in per if t["diverged"]]
            seeds = ", ".join(str(row["seed"]) for row in rows) if kind != "friction" else "–"
            which = ", ".join(f"{i}" + (f" ×{diverged.count(i)}" if diverged.count(i) > 1 else "")
                              for i in sorted(set(diverged)))  # fmt: skip
            lines.append(
                f"| {kind} | {size:+g} | {seeds} | {len(diverged)} of {len(per)} | {which or '–'} | "
                f"{_median(per, 'tracking_rms_mm')} | {_median(per, 'depth_beyond_mujoco_mm')} |"
            )
        lines.append("")
    return "\n".join(lines)


def _median(per: list[dict], key: str) -> str:
    values = [t[key] for t in per if t[key] is not None]
    return f"{float(np.median(values)):.4g}" if values else "–"


@hydra.main(version_base="1.3", config_path="../conf", config_name="sensitivity")
def main(cfg: DictConfig) -> None:
    try:
        results = run(cfg)
    except (ConfigError, MenagerieUnavailable) as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    out = pathlib.Path(str(cfg.output_dir))
    (out / "sensitivity.json").write_text(json.dumps(json_safe(results), indent=1) + "\n")
    text = table(results)
    (out / "sensitivity.md").write_text(text)
    print(text)
    print(out / "sensitivity.md")


if __name__ == "__main__":
    main()
