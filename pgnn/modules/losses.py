"""Pure loss and constraint functions (no state, no config).

Shapes: ``B`` samples, ``n`` joints (7), contact Jacobian rows ``k = 3``. Every function also takes
leading dimensions before ``B`` (the members of a stacked group, ``(K, B, ...)``) and reduces over
``B`` (and ``n``) only, returning one value per leading index.
"""

from __future__ import annotations

import torch
from torch import Tensor

PENALTIES = ("hinge", "squared_hinge")


def mse(pred: Tensor, target: Tensor) -> Tensor:
    """Mean squared error over samples and joints (paper Eq. 9), in the units given: ``(..., B, n) -> (...)``."""
    return torch.mean((pred - target) ** 2, dim=(-2, -1))


def contact_acceleration(*, qdd: Tensor, u: Tensor, jc: Tensor, jdot_qd: Tensor | None = None) -> Tensor:
    """Normal acceleration of the contact point, ``s = uᵀ J_c q̈ (+ uᵀ J̇_c q̇)``.

    Args:
        qdd: (B, n) joint accelerations in physical units, rad/s^2.
        u: (B, 3) unit contact normal (plane -> cone); zeros when free.
        jc: (B, 3, n) translational contact Jacobian.
        jdot_qd: (B, 3) ``J̇_c q̇`` in m/s^2; added when given (exact second-order form, paper Eq. 7).

    Returns:
        s: (..., B) in m/s^2; ``s < 0`` means the prediction accelerates into the surface.
    """
    if qdd.ndim < 2 or jc.shape != (*qdd.shape[:-1], u.shape[-1], qdd.shape[-1]):
        raise ValueError(f"shapes do not match: qdd {tuple(qdd.shape)}, u {tuple(u.shape)}, jc {tuple(jc.shape)}")
    a = torch.matmul(jc, qdd.unsqueeze(-1)).squeeze(-1)  # (..., B, 3) Cartesian acceleration of the contact point
    if jdot_qd is not None:
        a = a + jdot_qd
    return (u * a).sum(-1)


def members_contact_acceleration(qdd: Tensor, batch: dict[str, Tensor], second_order: Tensor) -> Tensor:
    """(K, B) ``s`` of K members' predictions ``qdd: (K, B, n)`` on one shared batch, with ``uᵀ J̇_c q̇``
    where ``second_order`` (K,) is set."""
    k = qdd.shape[0]
    u, jc = batch["u"].expand(k, *batch["u"].shape), batch["jc"].expand(k, *batch["jc"].shape)
    s = contact_acceleration(qdd=qdd, u=u, jc=jc)
    if bool(second_order.any()):
        jdot = batch["jdot_qd"].expand(k, *batch["jdot_qd"].shape)
        s2 = contact_acceleration(qdd=qdd, u=u, jc=jc, jdot_qd=jdot)
        s = torch.where(second_order.unsqueeze(-1), s2, s)
    return s


def contact_penalty(s: Tensor, *, phi: Tensor, penalty: str = "hinge") -> Tensor:
    """Mean over in-contact samples of ``relu(-s)`` (hinge) or ``relu(-s)^2`` (squared hinge).

    Args:
        s: (B,) normal contact acceleration, m/s^2.
        phi: (B,) contact activation, 1 in contact and 0 free.
        penalty: ``"hinge"`` (paper) or ``"squared_hinge"``.

    Returns:
        (...) (a scalar for one batch); exactly 0 (with a zero gradient) when no sample of the batch is in contact.
    """
    if penalty not in PENALTIES:
        raise ValueError(f"penalty = {penalty!r} is not one of {PENALTIES}")
    contact = phi > 0.5
    violation = torch.relu(-s)
    if penalty == "squared_hinge":
        violation = violation * violation
    # where(), not a product, so a non-finite s on a free sample cannot leak into the loss
    total = torch.where(contact, violation, torch.zeros_like(violation)).sum(-1)
    return total / contact.sum(-1).clamp(min=1)


def impenetrability(
    *,
    qdd: Tensor,
    u: Tensor,
    jc: Tensor,
    phi: Tensor,
    jdot_qd: Tensor | None = None,
    second_order: bool = False,
    penalty: str = "hinge",
) -> Tensor:
    """Impenetrability loss L_IMP (paper Eq. 10): penalises ``uᵀ J_c q̈ < 0`` on in-contact samples.

    Args:
        qdd: (B, n) predicted joint accelerations in physical units (de-standardised), rad/s^2.
        u: (B, 3) contact normal.
        jc: (B, 3, n) contact Jacobian.
        phi: (B,) contact activation.
        jdot_qd: (B, 3) ``J̇_c q̇``, used only when ``second_order`` is true.
        second_order: Add ``uᵀ J̇_c q̇`` (paper Eq. 7); the paper drops it (low velocities).
        penalty: ``"hinge"`` or ``"squared_hinge"``.

    Returns:
        (...) penalty (a scalar for one batch), 0 when the batch has no contact sample.
    """
    if second_order and jdot_qd is None:
        raise ValueError("second_order=True needs jdot_qd")
    s = contact_acceleration(qdd=qdd, u=u, jc=jc, jdot_qd=jdot_qd if second_order else None)
    return contact_penalty(s, phi=phi, penalty=penalty)


def violation_sums(s: Tensor, *, phi: Tensor) -> Tensor:
    """Sums for violation metrics, kept on device so they can be accumulated without a host sync.

    Returns:
        (..., 3) tensor: number of in-contact samples, number with ``s < 0``, and the sum of ``relu(-s)``.
    """
    contact = phi > 0.5
    return torch.stack(
        [
            contact.sum(-1).to(s.dtype),
            (contact & (s < 0)).sum(-1).to(s.dtype),
            torch.where(contact, torch.relu(-s), torch.zeros_like(s)).sum(-1),
        ],
        dim=-1,
    )


# What the projection lifts s to (m/s²), not 0: float32 rounding of q̈ (up to ~1e-4 m/s² in s at the
# accelerations of these data) must not leave a projected prediction just below the surface.
PROJECTION_MARGIN = 1e-3


def project_onto_contact(
    *,
    qdd: Tensor,
    u: Tensor,
    jc: Tensor,
    phi: Tensor,
    direction: Tensor,
    jdot_qd: Tensor | None = None,
    margin: float = PROJECTION_MARGIN,
) -> Tensor:
    """The closest q̈* to ``qdd`` in the metric of ``direction`` with ``s(q̈*) ≥ margin`` on in-contact samples.

    With a = J_cᵀu and ``direction`` = M⁻¹a (Gauss's principle of least constraint: the closest
    acceleration in the mass-matrix metric) or a (Euclidean),
    ``q̈* = q̈ + direction · relu(margin − s(q̈)) / (aᵀ direction)``; free samples, satisfied samples and
    samples with ``aᵀ direction ≤ 0`` (no normal direction) are left as they are.

    Args:
        qdd: (..., B, n) joint accelerations, rad/s².
        u, jc, phi, jdot_qd: as for ``contact_acceleration`` / ``contact_penalty``.
        direction: (..., B, n) the correction's direction.
        margin: The s (m/s²) a violating sample is lifted to.

    Returns:
        (..., B, n) projected q̈; differentiable in ``qdd`` (the projection is trained through).
    """
    s = contact_acceleration(qdd=qdd, u=u, jc=jc, jdot_qd=jdot_qd)
    gain = contact_acceleration(qdd=direction, u=u, jc=jc)  # aᵀ direction
    usable = (phi > 0.5) & (gain > 0)
    step = torch.where(usable, torch.relu(margin - s) / torch.where(usable, gain, torch.ones_like(gain)), 0.0)
    return qdd + direction * step.unsqueeze(-1)


def mass_direction(batch: dict[str, Tensor]) -> Tensor:
    """(…, B, n) M⁻¹J_cᵀu of the model's own mass matrix: the prior's where ``batch`` has ``minv_jct``
    (a structured model), else MuJoCo's recorded ``minv_a``."""
    if "minv_jct" in batch:
        return torch.matmul(batch["minv_jct"], batch["u"].unsqueeze(-1)).squeeze(-1)
    return batch["minv_a"]
