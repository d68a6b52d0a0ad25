"""Helpers for tests of the models on the rigid-body prior."""

from __future__ import annotations

import torch


def zero_residual(module) -> None:
    """A structured group's network output set to -r_mean / r_std everywhere: its residual r = o r_std + r_mean
    is zero, so a residual model is its prior alone."""
    last = module.net.n_layers - 1
    norm = module.normaliser
    with torch.no_grad():
        getattr(module.net, f"weight{last}").zero_()
        getattr(module.net, f"bias{last}").copy_((-norm.r_mean / norm.r_std).to(torch.float32).expand(1, 1, -1))
