"""Inverse kinematics of the cone tip: position plus the direction of the cone axis.

Damped least squares on a 6-row task (3 position rows, 3 axis-alignment rows whose
component along the current axis is projected out, so rotation about the cone axis is
free), with the remaining redundancy pulled towards a rest posture in the null space.
Waypoints along a path are solved in order, each warm-started from the previous
solution, so the joint path is continuous.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np


@dataclasses.dataclass(frozen=True)
class IKSettings:
    """Solver settings (all from ``env.ik``)."""

    max_iterations: int
    position_tolerance: float  # metres
    axis_tolerance: float  # radians
    damping: float
    step_limit: float  # max joint step per iteration, radians
    posture_gain: float  # fraction of the posture error corrected per iteration, in the null space
    nullspace_tolerance: float  # radians; the joint step below which the posture has settled

    @classmethod
    def from_config(cls, cfg) -> IKSettings:
        return cls(**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(cls)})


@dataclasses.dataclass(frozen=True)
class IKFailure:
    """Where a solve stopped short of the tolerances."""

    waypoint: int
    target: np.ndarray
    position_error: float
    axis_error: float


def tip_pose(model: mujoco.MjModel, data: mujoco.MjData, site: int) -> tuple[np.ndarray, np.ndarray]:
    """World position of ``site`` and the direction of its z axis (the cone axis, towards the apex)."""
    return data.site_xpos[site].copy(), data.site_xmat[site].reshape(3, 3)[:, 2].copy()


def solve_path(
    model: mujoco.MjModel,
    *,
    site: int,
    targets: np.ndarray,
    axis: np.ndarray,
    q_start: np.ndarray,
    q_rest: np.ndarray,
    settings: IKSettings,
) -> tuple[np.ndarray, IKFailure | None]:
    """Joint configurations that put ``site`` on each target with its z axis along ``axis``.

    Args:
        model: the scene model (only kinematics are used).
        site: id of the tip site.
        targets: (K, 3) world positions, metres.
        axis: (3,) desired unit direction of the cone axis, held along the whole path.
        q_start: (nq,) initial guess for the first waypoint.
        q_rest: (nq,) posture the null space is pulled towards.
        settings: solver settings.

    Returns:
        q: (K, nq) solutions, and the first failure (None when every waypoint converged).
    """
    data = mujoco.MjData(model)
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    q = np.clip(np.asarray(q_start, dtype=float), model.jnt_range[:, 0], model.jnt_range[:, 1])
    out = np.empty((len(targets), model.nq))
    for k, target in enumerate(np.asarray(targets, dtype=float)):
        q, position_error, axis_error = _solve_point(model, data, site, target, axis, q, q_rest, settings)
        out[k] = q
        if position_error > settings.position_tolerance or axis_error > settings.axis_tolerance:
            out[k:] = q
            return out, IKFailure(k, target, position_error, axis_error)
    return out, None


def _solve_point(model, data, site, target, axis, q, q_rest, settings) -> tuple[np.ndarray, float, float]:
    """Iterate until the task is met and the null-space pull towards ``q_rest`` has settled.

    Converging the null space too makes the solution a function of the target alone (the
    posture closest to ``q_rest`` on the self-motion manifold), not of the path that led
    there, so a closed circle gives a closed joint path without drift at the seam.

    The small vector operations are written out (``_cross``, ``_norm``, buffers for the stacked
    Jacobian and error): numpy's general ``cross``, ``vstack`` and ``clip`` spent most of the time
    here on argument handling. The arithmetic is the same, operation for operation.
    """
    lo, hi = model.jnt_range[:, 0], model.jnt_range[:, 1]
    jac = np.zeros((6, model.nv))  # rows 0-2: positional Jacobian; 3-5: angular, the axis component projected out
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    err = np.empty(6)
    eye = np.eye(model.nv)
    damping = settings.damping**2 * np.eye(6)
    settled = False
    for iteration in range(settings.max_iterations + 1):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        pos, current = tip_pose(model, data, site)
        e_pos = target - pos
        position_error = _norm(e_pos)
        axis_error = float(np.arccos(min(max(current @ axis, -1.0), 1.0)))
        mujoco.mj_jacSite(model, data, jacp, jacr, site)
        # Rows of the angular Jacobian along the current axis are projected out: spinning
        # the cone about its own axis neither helps nor hurts the task.
        jac[:3] = jacp
        np.subtract(jacr, (current[:, None] * current[None, :]) @ jacr, out=jac[3:])
        err[:3] = e_pos
        err[3:] = _cross(current, axis)
        pinv = jac.T @ np.linalg.inv(jac @ jac.T + damping)
        task_met = position_error < settings.position_tolerance and axis_error < settings.axis_tolerance
        if (task_met and settled) or iteration == settings.max_iterations:
            return q, position_error, axis_error
        dq = pinv @ err + (eye - pinv @ jac) @ (settings.posture_gain * (q_rest - q))
        norm = _norm(dq)
        if norm > settings.step_limit:
            dq *= settings.step_limit / norm
        previous, q = q, np.minimum(np.maximum(q + dq, lo), hi)
        # settled: the posture stopped moving (a joint limit can hold it where the pull is not zero)
        settled = _norm(q - previous) < settings.nullspace_tolerance
    raise AssertionError("unreachable")


def _norm(x: np.ndarray) -> float:
    """``float(np.linalg.norm(x))`` of a vector, as numpy computes it (the square root of ``x @ x``)."""
    return math.sqrt(x.dot(x))


def _cross(a: np.ndarray, b: np.ndarray) -> list[float]:
    """``np.cross(a, b)`` of two 3-vectors, component by component as numpy forms it."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return [a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0]
