"""Stepping only some of a group's members: which ones, their slices of the stacked tensors, and back.

Once members have stopped, stepping only the active ones saves their share of the work. The
member step then runs on copies of the chosen members' slices, which are written back after
the block; the members left out do not change.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor


def compaction(active: Sequence[bool]) -> list[int] | None:
    """The members to step: the active ones, padded with stopped ones to a power of two.

    The power of two bounds the graphs compiled over a group's life (K, then 2^j for j < log2 K).
    The padding members are inactive: they do not change.

    Returns:
        Member indices, the active ones first; None: step all K (nothing to save).
    """
    k, n = len(active), sum(active)
    size = 1 << max(n - 1, 0).bit_length()  # the smallest power of two >= n
    if n == 0 or size >= k:
        return None
    return [i for i in range(k) if active[i]] + [i for i in range(k) if not active[i]][: size - n]


def select(tensors: Sequence[Tensor], chosen: Tensor) -> list[Tensor]:
    """Copies of the ``chosen`` members' slices (along the leading member dimension) of each tensor."""
    return [t.detach().index_select(0, chosen) for t in tensors]


@torch.no_grad()
def write_back(targets: Sequence[Tensor], sources: Sequence[Tensor], chosen: Tensor) -> None:
    """Each ``sources`` tensor (the ``chosen`` members' slices) copied into its full ``targets`` tensor, in place."""
    for target, source in zip(targets, sources, strict=True):
        target.index_copy_(0, chosen, source)


def spread(values: Tensor, chosen: Tensor, k: int, *, dim: int = 0) -> Tensor:
    """``values`` of the ``chosen`` members along ``dim``, laid out over all ``k`` members (0 for the others)."""
    shape = list(values.shape)
    shape[dim] = k
    return values.new_zeros(shape).index_copy_(dim, chosen, values)
