"""How a block of minibatches is cut into calls of the fused member step (``member_step.member_steps``).

One call advances the stepped members through ``STEPS_PER_CALL`` minibatches: its overhead (the
compiled graph's guards and launch, a few hundred µs) is paid once for all of them. A gradient
probe runs before the step it falls on, so a call starts there; what is left over before a probe,
at ``max_steps`` or at the end of an epoch takes one step a call (a graph for every remainder
would cost a compilation each), and an epoch's short last minibatch is a call of its own.
"""

from __future__ import annotations

# Minibatches per compiled call: the graph is the step unrolled this many times. 16 is most of
# the gain at a compile time of the order of a minute (docs/performance.md).
STEPS_PER_CALL = 16


def step_chunks(
    rows: int, batch_size: int, *, done: int, probe_every: int | None, per_call: int = STEPS_PER_CALL
) -> list[tuple[int, int, bool]]:
    """The calls that step through a block of ``rows`` rows: ``(first step, steps, probe before it)`` each.

    Args:
        rows: The block's rows (minibatches of ``batch_size``, the last one possibly shorter).
        batch_size: Rows per optimiser step.
        done: Optimiser steps taken before the block; step ``done + i + 1`` is the block's step ``i``.
        probe_every: A gradient probe runs before every step whose number is a multiple of it (None: none).
        per_call: Steps of a full call.
    """
    full, short = divmod(rows, batch_size)
    probes = {i for i in range(full + 1) if probe_every and (done + i + 1) % probe_every == 0}
    calls, i = [], 0
    while i < full:
        end = min([j for j in probes if i < j < full] + [full])
        n = per_call if end - i >= per_call else 1
        calls.append((i, n, i in probes))
        i += n
    if short:
        calls.append((full, 1, full in probes))
    return calls
