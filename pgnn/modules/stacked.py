"""K networks of one architecture as one module: weights stacked along a leading member dimension.

The one place that knows about members (as mbrl-lib's ``EnsembleLinearLayer``): a layer's weight
is ``(K, in, out)`` and its bias ``(K, 1, out)``, a forward pass is one ``torch.baddbmm`` per layer,
and everything above sees ordinary tensors with a leading member dimension. Member ``k`` computes
what ``MLP`` ``k`` computes (``x Wᵀ + b`` with ``W = weight[k]ᵀ``); members never mix: the
gradient of a sum of member losses with respect to member ``k``'s weights is the gradient of
member ``k``'s own loss.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from pgnn.modules.networks import MLP


def stacked_forward(params: Sequence[Tensor], x: Tensor) -> Tensor:
    """The stacked ReLU MLP as a function of its parameters: ``[weight0, bias0, weight1, ...]``, ``x: (K, B, in)``.

    The compiled training step calls this, not the module, so that its graph depends on shapes
    only, not on which group's module it steps (one graph serves every group of one shape).
    """
    h = x
    n_layers = len(params) // 2
    for i in range(n_layers):
        h = torch.baddbmm(params[2 * i + 1], h, params[2 * i])
        if i < n_layers - 1:
            h = torch.relu(h)
    return h


class StackedMLP(nn.Module):
    """``K`` ReLU MLPs of equal widths, evaluated together.

    Args:
        members: The networks to stack (their current weights are copied); all of one architecture.
    """

    def __init__(self, members: Sequence[MLP]) -> None:
        super().__init__()
        if not members:
            raise ValueError("StackedMLP needs at least one member")
        linears = [[m for m in net.layers if isinstance(m, nn.Linear)] for net in members]
        shapes = {tuple(tuple(layer.weight.shape) for layer in layers) for layers in linears}
        if len(shapes) != 1:
            raise ValueError(f"members differ in architecture: {sorted(shapes)}")
        self.k = len(members)
        self.in_dim = members[0].in_dim
        self.out_dim = members[0].out_dim
        self.n_layers = len(linears[0])
        for i in range(self.n_layers):
            weight = torch.stack([layers[i].weight.detach().t() for layers in linears])  # (K, in, out)
            bias = torch.stack([layers[i].bias.detach().unsqueeze(0) for layers in linears])  # (K, 1, out)
            self.register_parameter(f"weight{i}", nn.Parameter(weight.contiguous()))
            self.register_parameter(f"bias{i}", nn.Parameter(bias.contiguous()))

    def forward(self, x: Tensor) -> Tensor:
        """``x: (K, B, in)`` (or ``(B, in)``, given to every member) -> ``(K, B, out)``."""
        h = x.expand(self.k, *x.shape) if x.ndim == 2 else x
        return stacked_forward(list(self.parameters())[: 2 * self.n_layers], h)  # not a structure's own ones

    @torch.no_grad()
    def member_state_dict(self, k: int) -> dict[str, Tensor]:
        """Member ``k``'s weights as ``MLP.state_dict()`` keys and layouts (``layers.<j>.weight: (out, in)``)."""
        return {
            mlp: self.member_layout(stacked, getattr(self, stacked)[k]).clone()
            for stacked, mlp in self.member_parameter_names()
        }

    def member_parameter_names(self) -> list[tuple[str, str]]:
        """(stacked parameter name, MLP parameter name) in ``MLP.parameters()`` order."""
        pairs = []
        for i in range(self.n_layers):
            pairs += [(f"weight{i}", f"layers.{2 * i}.weight"), (f"bias{i}", f"layers.{2 * i}.bias")]
        return pairs

    def member_layout(self, name: str, value: Tensor) -> Tensor:
        """Member slice ``value`` of stacked parameter ``name`` in the MLP's layout (weights transposed)."""
        return value.t().contiguous() if name.startswith("weight") else value[0]
