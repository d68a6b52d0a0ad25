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
    """

    def __init__(self, in_dim: int, out_dim: int) -> None:
        super().__init__()
        self.register_buffer("x_mean", torch.zeros(in_dim))
        self.register_buffer("x_std", torch.ones(in_dim))
        self.register_buffer("y_mean", torch.zeros(out_dim))
        self.register_buffer("y_std", torch.ones(out_dim))

    @torch.no_grad()
    def fit(self, x: Tensor, y: Tensor) -> Normaliser:
        """Set the statistics from training data ``x: (N, in_dim)``, ``y: (N, out_dim)``; returns self."""
        x = x.to(torch.float64)
        y = y.to(torch.float64)
        for name, data in (("x", x), ("y", y)):
            mean = data.mean(0)
            std = data.std(0, unbiased=False)
            std = torch.where(std < MIN_STD, torch.ones_like(std), std)
            getattr(self, f"{name}_mean").copy_(mean)
            getattr(self, f"{name}_std").copy_(std)
        return self

    def normalise_x(self, x: Tensor) -> Tensor:
        """Physical inputs (B, in_dim) -> standardised."""
        return (x - self.x_mean) / self.x_std

    def normalise_y(self, y: Tensor) -> Tensor:
        """Physical targets (B, out_dim) -> standardised."""
        return (y - self.y_mean) / self.y_std

    def denormalise_y(self, y: Tensor) -> Tensor:
        """Standardised targets (B, out_dim) -> physical units (rad/s^2)."""
        return y * self.y_std + self.y_mean
