"""The plane as a rigid wall below the deepest penetration of the training data (``model.prior.wall_hz``).

A model on the rigid-body prior learns its contact from data in which the tip's depth barely varies
(about 0.02 mm on the flat plane, 0.3 mm on the 45° one): nothing it learns pushes the tip back out
once a rollout has driven it deeper than the data ever went, and in closed loop it sinks by a
millimetre or more. The wall is the one thing a user knows about the plane beyond the data: it is
rigid. On an in-contact state whose tip lies deeper than ``floor`` (the training data's deepest
in-contact tip distance, ``Normaliser.dist_floor``), the prediction is moved, as the projection moves
it (``losses.project_onto_contact``: Gauss's principle in the prior's mass-matrix metric, so along
M_prior⁻¹J_cᵀu: a force along the normal), to the nearest q̈ whose normal tip acceleration
``s = uᵀ(J_c q̈ + J̇_c q̇)`` is at least that of a critically damped spring-damper pulling the tip
back up to the floor::

    s ≥ ω² (floor − d) − 2ω v_n,   d the tip's signed distance to the plane (< floor),
                                   v_n = uᵀJ_c q̇, ω = 2π · wall_hz.

``residual_wall`` takes ω = 1 / 0.02 s, the time constant of MuJoCo's default contact (``solref``), so
below the floor the wall pushes about as MuJoCo's soft contact does (docs/models.md says why not stiffer).
Above the floor the prediction is the model's own. On the training data the wall never acts (the
floor is their minimum), so it changes no training step; it acts on validation and test states deeper
than any training one (their metrics include it, so early stopping may keep another epoch than without
the wall) and on the states a rollout drives there.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from pgnn.modules import losses


def wall_qdd(
    qdd: Tensor,
    *,
    tip_dist: Tensor,
    tip_vn: Tensor,
    u: Tensor,
    jc: Tensor,
    phi: Tensor,
    jdot_qd: Tensor,
    direction: Tensor,
    floor: Tensor,
    wall_hz: float,
) -> Tensor:
    """``qdd`` (…, B, n) with the wall's condition (module docstring) met on every in-contact row below ``floor``.

    Args:
        qdd: (…, B, n) predicted joint accelerations, rad/s².
        tip_dist: (B,) the tip's signed distance to the plane, m (negative: below the surface).
        tip_vn: (B,) the tip's normal velocity ``uᵀJ_c q̇``, m/s (negative: moving into the plane).
        u, jc, phi, jdot_qd: as for ``losses.contact_acceleration`` (the exact, second-order ``s``).
        direction: (…, B, n) the correction's direction, M_prior⁻¹J_cᵀu.
        floor: () the training data's deepest in-contact tip distance, m.
        wall_hz: The spring-damper's natural frequency, Hz (> 0).

    Returns:
        (…, B, n) q̈; rows above the floor, free rows and rows with no normal direction unchanged.
    """
    omega = 2.0 * math.pi * float(wall_hz)
    below = (phi > 0.5) & (tip_dist < floor)
    target = omega * omega * (floor - tip_dist) - 2.0 * omega * tip_vn  # (B,) m/s²
    s = losses.contact_acceleration(qdd=qdd, u=u, jc=jc, jdot_qd=jdot_qd)
    gain = losses.contact_acceleration(qdd=direction, u=u, jc=jc)  # aᵀ direction > 0 where a normal exists
    usable = below & (gain > 0)
    step = torch.where(usable, torch.relu(target - s) / torch.where(usable, gain, torch.ones_like(gain)), 0.0)
    return qdd + direction * step.unsqueeze(-1)


def normal_velocity(qd: Tensor, *, u: Tensor, jc: Tensor) -> Tensor:
    """(B,) ``uᵀJ_c q̇`` in m/s of (B, n) joint velocities (0 on free rows, where u and J_c are 0)."""
    return (u * torch.matmul(jc, qd.unsqueeze(-1)).squeeze(-1)).sum(-1)


def held_above_floor(
    qdd: Tensor,
    qd: Tensor,
    u: Tensor,
    phi: Tensor,
    *,
    jc: Tensor,
    jdot_qd: Tensor,
    minv_jct: Tensor,
    tip_dist: Tensor,
    floor: Tensor,
    wall_hz: float,
) -> Tensor:
    """A trained model's prediction ``qdd`` (B, n) held by its wall, in physical units: ``wall_qdd`` computed
    in float64 (its direction the prior's M⁻¹J_cᵀu, ``minv_jct`` (B, n, 3)), returned in ``qdd``'s precision.

    ``floor``: () the model's ``Normaliser.dist_floor``, or (B,) one per row (models stacked for rollouts).
    """
    f64 = {"device": qdd.device, "dtype": torch.float64}
    jc, u, phi, jdot_qd, tip_dist, qd = (t.to(**f64) for t in (jc, u, phi, jdot_qd, tip_dist, qd))
    out = wall_qdd(
        qdd.to(**f64),
        tip_dist=tip_dist,
        tip_vn=normal_velocity(qd, u=u, jc=jc),
        u=u,
        jc=jc,
        phi=phi,
        jdot_qd=jdot_qd,
        direction=losses.mass_direction({"minv_jct": minv_jct.to(**f64), "u": u}),
        floor=floor.to(**f64),
        wall_hz=wall_hz,
    )
    return out.to(qdd.dtype)
