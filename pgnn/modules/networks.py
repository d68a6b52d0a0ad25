"""Plain ``nn.Module`` networks."""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import hydra
import torch
from torch import Tensor, nn


class MLP(nn.Module):
    """Fully connected ReLU network (paper: 25 -> 3 x 21 ReLU -> 7).

    Args:
        in_dim: Input width (3n + 4 = 25 for the Panda: q, qd, tau, u, phi).
        hidden: Width of each hidden layer.
        out_dim: Output width (n = 7 joint accelerations).
    """

    def __init__(self, *, in_dim: int = 25, hidden: Sequence[int] = (21, 21, 21), out_dim: int = 7) -> None:
        super().__init__()
        widths = [int(in_dim), *(int(h) for h in hidden)]
        layers: list[nn.Module] = []
        for a, b in itertools.pairwise(widths):
            layers += [nn.Linear(a, b), nn.ReLU()]
        layers.append(nn.Linear(widths[-1], int(out_dim)))
        self.layers = nn.Sequential(*layers)
        self.in_dim = int(in_dim)
        self.out_dim = int(out_dim)

    def forward(self, x: Tensor) -> Tensor:
        """Map standardised inputs ``x: (B, in_dim)`` to standardised outputs ``(B, out_dim)``."""
        return self.layers(x)


def member_net(net: dict, seed: int | None) -> nn.Module:
    """The network of config ``net`` (``_target_`` and its arguments) initialised under ``seed``.

    The global RNG is left as it was; None: the initial weights are drawn from it.
    """
    if seed is None:
        return hydra.utils.instantiate(net)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return hydra.utils.instantiate(net)
