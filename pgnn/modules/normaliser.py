"""Input/target standardisation that travels with the model (registered buffers, so it is in checkpoints)."""

from __future__ import annotations

import torch
from torch import Tensor, nn

# A column whose training std is below this (e.g. u_x on a flat plane, always 0) is only centred.
MIN_STD = 1e-8


class Normaliser(nn.Module):
    """Affine standardisation ``(x - mean) / std`` of inputs and targets.

    Args:
        in_dim: Input width.
        out_dim: Target width.
        prior: Also hold the statistics of a structured model (``pgnn.modules.structure``): the
            training residuals' mean ``r_mean`` and std ``r_std`` (q̈ − q̈_prior, per joint) and the RMS normal contact
            force ``force_scale`` (N); set by ``fit_prior``. Such a model also holds ``x_varied``:
            an input column that never varied in training (φ and u on the flat plane, where every
            sample is in contact) is held at its training value, so a state the data never showed
            (a lift-off) does not meet first-layer weights that never received a gradient. And
            ``dist_floor``: the training data's deepest in-contact tip distance (m), the floor of
            the wall (``pgnn.modules.wall``); -inf (no floor) in a checkpoint from before it.
    """

    def __init__(self, in_dim: int, out_dim: int, *, prior: bool = False) -> None:
        super().__init__()
        self.register_buffer("x_mean", torch.zeros(in_dim))
        self.register_buffer("x_std", torch.ones(in_dim))
        self.register_buffer("y_mean", torch.zeros(out_dim))
        self.register_buffer("y_std", torch.ones(out_dim))
        self.prior = bool(prior)
        if self.prior:
            self.register_buffer("r_mean", torch.zeros(out_dim))
            self.register_buffer("r_std", torch.ones(out_dim))
            self.register_buffer("force_scale", torch.ones(()))
            self.register_buffer("x_varied", torch.ones(in_dim, dtype=torch.bool))
            self.register_buffer("dist_floor", torch.zeros((), dtype=torch.float64))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs) -> None:
        if self.prior and prefix + "r_mean" in state_dict and prefix + "dist_floor" not in state_dict:
            state_dict[prefix + "dist_floor"] = torch.tensor(-torch.inf, dtype=torch.float64)  # before the wall
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    @torch.no_grad()
    def fit(self, x: Tensor, y: Tensor) -> Normaliser:
        """Set the statistics from training data ``x: (N, in_dim)``, ``y: (N, out_dim)``; returns self."""
        x = x.to(torch.float64)
        y = y.to(torch.float64)
        for name, data in (("x", x), ("y", y)):
            mean = data.mean(0)
            std = data.std(0, unbiased=False)
            if name == "x" and self.prior:
                self.x_varied.copy_(std >= MIN_STD)
            std = torch.where(std < MIN_STD, torch.ones_like(std), std)
            getattr(self, f"{name}_mean").copy_(mean)
            getattr(self, f"{name}_std").copy_(std)
        return self

    @torch.no_grad()
    def fit_prior(
        self,
        y: Tensor,
        prior_qdd: Tensor,
        minv_jct: Tensor,
        jc: Tensor,
        u: Tensor,
        phi: Tensor,
        *,
        tip_dist: Tensor,
    ) -> Normaliser:
        """Set a structured model's statistics from the training samples; returns self.

        Args:
            y: (N, n) physical targets q̈. prior_qdd: (N, n) the prior's q̈. minv_jct: (N, n, 3) M_prior⁻¹J_cᵀ.
            jc: (N, 3, n) contact Jacobian. u: (N, 3) contact normal. phi: (N,) contact flag.
            tip_dist: (N,) the tip's signed distance to the plane, m; sets ``dist_floor``, their
                minimum over the contact samples (0 without contact).

        ``force_scale`` is the RMS over contact samples of the normal force that explains the normal
        tip acceleration the prior misses: ``uᵀJ_c (q̈ − q̈_prior) / (uᵀ J_c M⁻¹J_cᵀ u)``; 1 N without contact.
        """
        residual = (y - prior_qdd).to(torch.float64)
        std = residual.std(0, unbiased=False)
        self.r_mean.copy_(residual.mean(0))
        self.r_std.copy_(torch.where(std < MIN_STD, torch.ones_like(std), std))
        contact = phi > 0.5
        if bool(contact.any()):
            jc, u, minv_jct = (t[contact].to(torch.float64) for t in (jc, u, minv_jct))
            missed = (u * torch.matmul(jc, residual[contact].unsqueeze(-1)).squeeze(-1)).sum(-1)
            compliance = (u * torch.matmul(jc, torch.matmul(minv_jct, u.unsqueeze(-1))).squeeze(-1)).sum(-1)
            force = missed / compliance.clamp(min=1e-12)
            self.force_scale.copy_(force.pow(2).mean().sqrt().clamp(min=1e-6))
            self.dist_floor.copy_(tip_dist[contact].to(torch.float64).min())
        return self

    def structure_stats(self) -> dict[str, Tensor] | None:
        """What a structured model's forward pass reads (``pgnn.modules.structure``); None without a prior."""
        if not self.prior:
            return None
        return {
            "y_mean": self.y_mean,
            "y_std": self.y_std,
            "r_mean": self.r_mean,
            "r_std": self.r_std,
            "force_scale": self.force_scale,
        }

    def normalise_x(self, x: Tensor) -> Tensor:
        """Physical inputs (B, in_dim) -> standardised."""
        return (x - self.x_mean) / self.x_std

    def hold_unvaried(self, x: Tensor) -> Tensor:
        """Standardised inputs with a structured model's never-varied columns at 0, their training value."""
        return torch.where(self.x_varied, x, torch.zeros_like(x))

    def normalise_y(self, y: Tensor) -> Tensor:
        """Physical targets (B, out_dim) -> standardised."""
        return (y - self.y_mean) / self.y_std

    def denormalise_y(self, y: Tensor) -> Tensor:
        """Standardised targets (B, out_dim) -> physical units (rad/s^2)."""
        return y * self.y_std + self.y_mean
