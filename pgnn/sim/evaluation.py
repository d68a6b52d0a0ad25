"""A model's closed- and open-loop scores on some recorded trajectories of an env, as one JSON-friendly dict.

The pieces: the trajectories simulated again at the simulation rate (``pgnn.sim.reference``), the
model run in their place (``pgnn.sim.harness``) and scored against them (``pgnn.sim.scores``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from pgnn.errors import ConfigError
from pgnn.results import json_safe
from pgnn.sim.circles import sample_circles
from pgnn.sim.harness import (
    OPEN_LOOP_HORIZONS,
    OPEN_LOOP_STRIDE,
    ClosedLoopRun,
    Predict,
    closed_loop,
    open_loop_error,
)
from pgnn.sim.integration import INTEGRATOR_NAMES
from pgnn.sim.reference import ReferenceTrajectory, reference_trajectory
from pgnn.sim.scene import Scene, build_scene
from pgnn.sim.scores import DIVERGENCE_THRESHOLD, closed_loop_metrics, height_trace, mean_scores


def evaluate_model(
    *,
    predict: Predict,
    env_cfg,
    arrays: Mapping[str, np.ndarray],
    trajectories: Sequence[int],
    scene: Scene | None = None,
    references: Sequence[ReferenceTrajectory] | None = None,
    horizons: Sequence[int] = OPEN_LOOP_HORIZONS,
    stride: int = OPEN_LOOP_STRIDE,
    threshold: float = DIVERGENCE_THRESHOLD,
) -> dict:
    """Closed- and open-loop scores of a model on some trajectories of an env, as a JSON-friendly dict.

    Args:
        predict: the model (``pgnn.sim.harness``).
        env_cfg: the ``env`` config the data was generated with.
        arrays: the env's dataset arrays (``Dataset.arrays``: ``SAMPLE_FIELDS``, all trajectories).
        trajectories: indices to evaluate (e.g. ``split_trajectories(...).test``).
        scene: the compiled scene; built from ``env_cfg`` when None.
        references: ``references_of(scene=..., env_cfg=..., arrays=..., trajectories=...)``, when the caller
            scores several models on the same trajectories; made here when None.
        horizons, stride: open-loop settings (``open_loop_error``).
        threshold: divergence distance, m.

    Returns:
        ``{"env", "settings", "trajectories": [per trajectory: closed_loop_metrics,
        "open_loop_q_rms_rad": {horizon: rad} and "trace": height_trace], "mean": {...}}``. ``mean`` averages each
        metric over the trajectories where it is defined (not None): ``tracking_*`` over those
        that did not blow up, ``time_to_divergence_s`` over those that diverged; it adds
        ``diverged_fraction`` and ``blew_up_fraction``. Non-finite numbers are None.

    Raises:
        ConfigError: an index not in the data, or data that this env config does not reproduce.
    """
    scene = scene if scene is not None else build_scene(env_cfg)
    if references is None:
        references = references_of(scene=scene, env_cfg=env_cfg, arrays=arrays, trajectories=trajectories)
    runs = closed_loop(predict=predict, scene=scene, env_cfg=env_cfg, references=references)
    errors = [
        open_loop_error(predict=predict, scene=scene, env_cfg=env_cfg, reference=ref, horizons=horizons, stride=stride)
        for ref in references
    ]
    return report(
        scene=scene,
        env_cfg=env_cfg,
        references=references,
        runs=runs,
        errors=errors,
        horizons=horizons,
        stride=stride,
        threshold=threshold,
    )


def report(
    *,
    scene: Scene,
    env_cfg,
    references: Sequence[ReferenceTrajectory],
    runs: Sequence[ClosedLoopRun],
    errors: Sequence[Mapping[int, float]],
    horizons: Sequence[int],
    stride: int,
    threshold: float,
) -> dict:
    """``evaluate_model``'s dict of one model's closed-loop ``runs`` and open-loop ``errors``, one per reference."""
    per_traj = []
    for run, ref, error in zip(runs, references, errors, strict=True):
        metrics = closed_loop_metrics(run=run, reference=ref, plane=scene.plane, threshold=threshold)
        metrics["open_loop_q_rms_rad"] = json_safe(dict(error))
        metrics["trace"] = height_trace(run=run, reference=ref, plane=scene.plane)
        per_traj.append(metrics)
    return {
        "env": str(env_cfg.name),
        "settings": {
            "timestep_s": float(scene.model.opt.timestep),
            "integrator": INTEGRATOR_NAMES[int(scene.model.opt.integrator)],
            "divergence_threshold_mm": threshold * 1e3,
            "open_loop_horizons_steps": sorted({int(n) for n in horizons}),
            "open_loop_stride_samples": int(stride),
        },
        "trajectories": per_traj,
        "mean": mean_scores(per_traj),
    }


def references_of(
    *, scene: Scene, env_cfg, arrays: Mapping[str, np.ndarray], trajectories: Sequence[int]
) -> list[ReferenceTrajectory]:
    """The reference of each index in ``trajectories`` from its samples in ``arrays``; ConfigError if one is missing."""
    circles = sample_circles(
        env_cfg.circle, plane=scene.plane, n_trajectories=int(env_cfg.n_trajectories), seed=int(env_cfg.seed)
    )
    present = set(np.unique(arrays["traj"]).tolist())
    references = []
    for i in trajectories:
        if int(i) not in present or not 0 <= int(i) < len(circles):
            raise ConfigError(f"trajectory {i} is not in the data of env {env_cfg.name} (it has {sorted(present)})")
        rows = np.flatnonzero(arrays["traj"] == int(i))
        rows = rows[np.argsort(arrays["t"][rows], kind="stable")]
        recorded = {k: np.asarray(v)[rows] for k, v in arrays.items()}
        references.append(reference_trajectory(scene=scene, env_cfg=env_cfg, circle=circles[int(i)], recorded=recorded))
    return references
