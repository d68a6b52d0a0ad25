"""Stepping only some of a group's members: which ones, their slices of the stacked tensors, and back.

Once members have stopped, stepping only the active ones saves their share of the work; so does stepping one
of two training twins (members that take the same optimiser steps, ``member_settings.training_twins``) and
copying its state to the other. The member step then runs on copies of the chosen members' slices, which are
written back after the block; the members left out do not change, or get their twin's state.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor


def shadowed(active: Sequence[bool], twins: Sequence[int | None]) -> list[tuple[int, int]]:
    """``(member, twin)`` of each active member whose training twin (``member_settings.training_twins``) is active
    too: stepping the twin is enough, the member gets a copy of its state (``copy_twins``) after each block."""
    return [(k, t) for k, t in enumerate(twins) if t is not None and active[k] and active[t]]


def compaction(active: Sequence[bool], shadows: Sequence[tuple[int, int]] = ()) -> list[int] | None:
    """The members to step: the active ones but the ``shadows``' members, padded with stopped ones to a power of two.

    The power of two bounds the graphs compiled over a group's life (K, then 2^j for j < log2 K).
    The padding members are inactive: they do not change. With shadowed members and too few stopped
    ones to pad, exactly the members to step (one more graph: e.g. 20 of a group of 30 with 10 twins).

    Returns:
        Member indices, the stepped ones first; None: step all K (nothing to save).
    """
    k = len(active)
    skipped = {member for member, _ in shadows}
    stepped = [i for i in range(k) if active[i] and i not in skipped]
    n = len(stepped)
    size = 1 << max(n - 1, 0).bit_length()  # the smallest power of two >= n
    if n == 0 or (size >= k and not skipped):
        return None
    padding = [i for i in range(k) if not active[i]][: size - n]
    return stepped + padding if size < k and len(padding) == size - n else stepped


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


@torch.no_grad()
def copy_twins(tensors: Sequence[Tensor], shadows: Sequence[tuple[int, int]], *, dim: int = 0) -> None:
    """Each shadowed member's slice (along ``dim``) of each tensor set to its twin's, in place."""
    if not shadows:
        return
    device = tensors[0].device
    members = torch.tensor([member for member, _ in shadows], device=device)
    twins = torch.tensor([twin for _, twin in shadows], device=device)
    for tensor in tensors:
        tensor.index_copy_(dim, members, tensor.index_select(dim, twins))
