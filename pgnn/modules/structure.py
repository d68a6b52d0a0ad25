"""Physics-structured models: a network on top of the rigid-body prior instead of in its place.

``q̈_prior = M_prior⁻¹ (τ + h_prior)`` is the robot's contact-free forward dynamics
(``pgnn.sim.prior``, with ``model.prior.error``), evaluated by the data module for every sample
(``prior_qdd``) together with ``M_prior⁻¹ J_cᵀ`` (``minv_jct``). Two structures:

- ``residual`` (``model=residual``): ``q̈ = q̈_prior + r``, the network's output ``o`` being the
  residual standardised with the training residuals' mean and std per joint:
  ``r = o · r_std + r_mean``. It is trained on that standardised residual (``residual_weights``):
  the MSE of ``o`` against ``(q̈ − q̈_prior − r_mean) / r_std``. Standardised, not only scaled: in
  contact the prior's residual is mostly a near-constant part (the plane holding the arm up) and
  the network has to learn its variation.
- ``contact_force`` (``model=contact_force``): ``q̈ = q̈_prior + φ · M⁻¹J_cᵀ (u f_n + T f_t)``,
  where the network (3 outputs ``o``) sets the contact force: the normal force
  ``f_n = F · softplus(o₀) ≥ 0`` (the plane can only push: Signorini's condition in the force
  domain) and the tangential force ``f_t = μ f_n · g / sqrt(1 + |g|²)`` with ``g = (o₁, o₂)``, so
  ``|f_t| < μ f_n``: inside the friction cone. ``μ = softplus(μ_raw)`` is one learned parameter
  per member. ``T`` is an orthonormal tangent basis of the plane (``tangent_basis``) and ``F`` the
  training data's RMS normal contact force (``force_scale``, N), so ``o`` is of order one. In
  free motion (φ = 0) the model is the prior alone, whatever the network's weights. Trained, as the
  residual model, on its error scaled per joint by ``r_std`` (``residual_weights``).

Both return standardised q̈ predictions, so the MSE, the paper's penalty (available on each), the
projection, validation and the test metrics see them as they see an FFNN's.
"""

from __future__ import annotations

import torch
from torch import Tensor

STRUCTURES = ("residual", "contact_force")
NET_OUTPUTS = {"residual": None, "contact_force": 3}  # None: one per joint
EXTRA_PARAMETERS = {"residual": (), "contact_force": ("mu_raw",)}  # per member, after the network's
PRIOR_FIELDS = ("prior_qdd", "minv_jct")  # what a structured model reads from a batch beside the penalty's fields


def tangent_basis(u: Tensor) -> tuple[Tensor, Tensor]:
    """Two unit tangents ``t₁, t₂`` orthogonal to the unit normal ``u`` (…, 3) and to each other.

    ``t₁`` is the x axis (or, where u is within 25° of it, the y axis) made orthogonal to u;
    ``t₂ = u × t₁``. Where u is zero (free samples) the result is finite and unused.
    """
    ex = torch.zeros_like(u)
    ex[..., 0] = 1.0
    ey = torch.zeros_like(u)
    ey[..., 1] = 1.0
    a = torch.where(u[..., :1].abs() > 0.9, ey, ex)
    t1 = a - (a * u).sum(-1, keepdim=True) * u
    t1 = t1 / t1.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    return t1, torch.linalg.cross(u, t1)


def contact_force(out: Tensor, mu_raw: Tensor, u: Tensor, force_scale: Tensor) -> Tensor:
    """The Cartesian contact force (…, B, 3) in N of network outputs ``out`` (…, B, 3).

    Args:
        out: The network's outputs: normal, then the two tangential ones.
        mu_raw: (…, 1, 1) per member (or a scalar): the friction coefficient before softplus.
        u: (…, B, 3) unit contact normal (plane -> cone).
        force_scale: () the training data's RMS normal contact force, N.
    """
    f_n = torch.nn.functional.softplus(out[..., 0]) * force_scale  # (…, B) >= 0
    g = out[..., 1:3]
    mu = torch.nn.functional.softplus(mu_raw).reshape(*mu_raw.shape[:-2], 1) if mu_raw.ndim >= 2 else mu_raw
    f_t = (mu * f_n).unsqueeze(-1) * g / torch.sqrt(1.0 + (g * g).sum(-1, keepdim=True))  # |f_t| < μ f_n
    t1, t2 = tangent_basis(u)
    return u * f_n.unsqueeze(-1) + t1 * f_t[..., :1] + t2 * f_t[..., 1:]


def structured_qdd(structure: str, out: Tensor, extra: list[Tensor], batch: dict[str, Tensor], stats: dict) -> Tensor:
    """Physical q̈ (…, B, n) of a structured model whose network gave ``out``.

    Args:
        structure: One of ``STRUCTURES``.
        out: (…, B, outputs) the network's outputs.
        extra: The structure's per-member parameters (``EXTRA_PARAMETERS``), each (K, 1, 1).
        batch: ``prior_qdd`` (…, B, n), ``minv_jct`` (…, B, n, 3), ``u`` (…, B, 3), ``phi`` (…, B).
        stats: ``r_mean``, ``r_std`` (n,), ``force_scale`` () (the normaliser's).
    """
    if structure == "residual":
        return batch["prior_qdd"] + out * stats["r_std"] + stats["r_mean"]
    if structure == "contact_force":
        force = contact_force(out, extra[0], batch["u"], stats["force_scale"])
        generalised = torch.matmul(batch["minv_jct"], force.unsqueeze(-1)).squeeze(-1)  # M⁻¹J_cᵀ f, rad/s²
        return batch["prior_qdd"] + (batch["phi"] > 0.5).unsqueeze(-1) * generalised
    raise ValueError(f"structure = {structure!r} is not one of {STRUCTURES}")


def structured_pred(structure: str, out: Tensor, extra: list[Tensor], batch: dict[str, Tensor], stats: dict) -> Tensor:
    """``structured_qdd`` standardised with the targets' statistics (``y_mean``, ``y_std`` in ``stats``)."""
    return (structured_qdd(structure, out, extra, batch, stats) - stats["y_mean"]) / stats["y_std"]


def residual_weights(stats: dict) -> Tensor:
    """(n,) per-joint factors turning a standardised-q̈ error into a standardised-residual one: ``y_std / r_std``."""
    return stats["y_std"] / stats["r_std"]
