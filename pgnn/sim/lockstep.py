"""Many models rolled out together on the same trajectories of an env: one model call per simulation step.

``evaluate_models`` is ``evaluate_model`` (``pgnn.sim.evaluation``) for M models at once: every
model × trajectory is a row of one closed loop, and every model × trajectory × start point a row of
one open loop (``pgnn.sim.harness.closed_loop_rows`` / ``open_loop_rows``), so a simulation step
makes one call of a ``RowsPredict`` for all of them; MuJoCo's kinematics, contact and mass matrix are
still computed per row, at that row's own state, exactly as for one model. The references (MuJoCo's
own simulation of the trajectories) are computed once for all models.

A ``RowsPredict`` is told each row's model, and each row's *group*: the rows that one model
rolled out alone would have predicted in one call (its running trajectories in the closed loop, one
trajectory's start points in the open loop). ``per_model`` calls each model on its groups, so that
every model sees exactly the calls it sees alone and its scores are bitwise the same;
``pgnn.modules.lockstep`` stacks networks into one call instead.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Protocol

import numpy as np

from pgnn.sim.evaluation import references_of, report
from pgnn.sim.harness import (
    OPEN_LOOP_HORIZONS,
    OPEN_LOOP_STRIDE,
    OpenLoopStart,
    Predict,
    closed_loop_rows,
    open_loop_rows,
    open_loop_starts,
)
from pgnn.sim.reference import ReferenceTrajectory
from pgnn.sim.scene import Scene, build_scene
from pgnn.sim.scores import DIVERGENCE_THRESHOLD


class RowsPredict(Protocol):
    """Several models' q̈ in one call: a ``Predict``'s arguments for B rows, and for each row
    ``models`` (B,) its model's index and ``groups`` (B,) its group (module docstring)."""

    def __call__(
        self,
        q: np.ndarray,
        qd: np.ndarray,
        tau: np.ndarray,
        u: np.ndarray,
        phi: np.ndarray,
        *,
        jc: np.ndarray,
        minv_a: np.ndarray,
        jdot_qd: np.ndarray,
        models: np.ndarray,
        groups: np.ndarray,
    ) -> np.ndarray: ...


def per_model(predicts: Sequence[Predict]) -> RowsPredict:
    """A ``RowsPredict`` that calls ``predicts[m]`` on each group of model m's rows (in row order)."""

    def predict(q, qd, tau, u, phi, *, jc, minv_a, jdot_qd, models, groups) -> np.ndarray:
        out = np.empty_like(q)
        for group in np.unique(groups):
            rows = np.flatnonzero(groups == group)
            model = predicts[int(models[rows[0]])]
            out[rows] = model(
                q[rows],
                qd[rows],
                tau[rows],
                u[rows],
                phi[rows],
                jc=jc[rows],
                minv_a=minv_a[rows],
                jdot_qd=jdot_qd[rows],
            )
        return out

    return predict


def evaluate_models(
    *,
    predict: RowsPredict,
    n_models: int,
    env_cfg,
    arrays: Mapping[str, np.ndarray],
    trajectories: Sequence[int],
    scene: Scene | None = None,
    references: Sequence[ReferenceTrajectory] | None = None,
    horizons: Sequence[int] = OPEN_LOOP_HORIZONS,
    stride: int = OPEN_LOOP_STRIDE,
    threshold: float = DIVERGENCE_THRESHOLD,
) -> list[dict]:
    """``evaluate_model`` of each of ``n_models`` models on the same trajectories, all in lockstep.

    Args:
        predict: the models, row by row (``RowsPredict``; ``per_model`` of ``Predict`` s).
        n_models: how many models ``predict`` holds (indices 0 … n_models - 1).
        env_cfg, arrays, trajectories, scene, horizons, stride, threshold: as for ``evaluate_model``.
        references: ``references_of`` those trajectories, when the caller has them (models rolled out in parts).

    Returns:
        One ``evaluate_model`` dict per model, in order.
    """
    scene = scene if scene is not None else build_scene(env_cfg)
    if references is None:
        references = references_of(scene=scene, env_cfg=env_cfg, arrays=arrays, trajectories=trajectories)
    n_refs = len(references)
    # closed loop: row m * n_refs + r is model m on reference r; a model's rows form one group
    row_model = np.repeat(np.arange(n_models), n_refs)
    runs = closed_loop_rows(
        call=_row_call(predict, row_model, row_model),
        scene=scene,
        env_cfg=env_cfg,
        references=[ref for _ in range(n_models) for ref in references],
    )
    errors = _open_loops(
        predict, n_models, scene=scene, env_cfg=env_cfg, references=references, horizons=horizons, stride=stride
    )
    return [
        report(
            scene=scene,
            env_cfg=env_cfg,
            references=references,
            runs=runs[m * n_refs : (m + 1) * n_refs],
            errors=errors[m * n_refs : (m + 1) * n_refs],
            horizons=horizons,
            stride=stride,
            threshold=threshold,
        )
        for m in range(n_models)
    ]


def _open_loops(predict: RowsPredict, n_models: int, *, scene, env_cfg, references, horizons, stride) -> list[dict]:
    """``open_loop_error`` of every model on every reference, one open loop: errors[m * n_refs + r]."""
    n_refs = len(references)
    if not n_refs:
        return []
    # the start points of model m on reference r form group m * n_refs + r
    per_ref = [open_loop_starts(ref, horizons, stride) for ref in references]
    sorted_horizons = per_ref[0][0]
    longest = sorted_horizons[-1]
    parts = [OpenLoopStart.of(ref, starts, longest) for ref, (_, starts) in zip(references, per_ref, strict=True)]
    start = OpenLoopStart.concatenate([p for _ in range(n_models) for p in parts])
    row_group = np.concatenate([np.full(g.stop - g.start, i, dtype=np.int64) for i, g in enumerate(start.groups)])
    call = _row_call(predict, row_group // n_refs, row_group)
    return open_loop_rows(call=call, scene=scene, env_cfg=env_cfg, start=start, horizons=sorted_horizons)


def _row_call(predict: RowsPredict, row_model: np.ndarray, row_group: np.ndarray):
    """``predict`` as the harness's ``RowCall``, with the models and groups of the rows stepped."""

    def call(q, qd, tau, features: dict[str, np.ndarray], rows: np.ndarray) -> np.ndarray:
        u, phi, jc, minv_a, jdot_qd = (features[k][rows] for k in ("u", "phi", "jc", "minv_a", "jdot_qd"))
        qdd = np.asarray(
            predict(
                q,
                qd,
                tau,
                u,
                phi,
                jc=jc,
                minv_a=minv_a,
                jdot_qd=jdot_qd,
                models=row_model[rows],
                groups=row_group[rows],
            ),
            dtype=float,
        )
        if qdd.shape != q.shape:
            raise ValueError(f"predict returned shape {qdd.shape}; expected {q.shape} (B, 7) joint accelerations")
        return qdd

    return call
