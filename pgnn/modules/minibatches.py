"""A block's minibatches: the consecutive ``batch_size`` slices a member group steps through.

The data module hands a group blocks of several minibatches per member, ``(K, rows, ...)``
(``TensorBatches``); the module takes one optimiser step per ``batch_size`` slice, and each step's
compiled graph reads contiguous ``(K, batch_size, ...)`` tensors. Each field is laid out step-major
once per block (one copy per field, not one per field and step), so each step's slice is a contiguous
view of it: the slices' own values in their own layout.
"""

from __future__ import annotations

from torch import Tensor


def minibatches(block: dict[str, Tensor], batch_size: int) -> list[dict[str, Tensor]]:
    """The consecutive ``batch_size`` slices of ``block`` along its rows (dim 1), each field contiguous.

    Args:
        block: field -> ``(K, rows, ...)``, every field with the same K and rows.
        batch_size: rows per minibatch; the last one holds the remainder when ``rows`` is not a multiple.

    Returns:
        One dict per minibatch, in order: field -> ``(K, n, ...)`` contiguous, ``n = batch_size`` but the last.
    """
    rows = next(iter(block.values())).shape[1]
    whole = rows // batch_size
    batches: list[dict[str, Tensor]] = []
    if whole:
        step_major = {
            k: v[:, : whole * batch_size].unflatten(1, (whole, batch_size)).transpose(0, 1).contiguous()
            for k, v in block.items()
        }  # (steps, K, batch_size, ...): step i's slice is a contiguous view
        batches = [{k: v[i] for k, v in step_major.items()} for i in range(whole)]
    if whole * batch_size < rows:
        batches.append({k: v[:, whole * batch_size :].contiguous() for k, v in block.items()})
    return batches
