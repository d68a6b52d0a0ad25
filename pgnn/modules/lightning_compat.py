"""The Lightning internals pgnn's training step relies on, in one place (checked against lightning 2.6).

The member step is its own optimiser (``pgnn.modules.member_step``: every member's Adam update as one
compiled function), so no ``torch.optim.Optimizer`` passes through Lightning's ``LightningOptimizer``,
whose ``step`` is what advances ``trainer.global_step`` under manual optimisation. The group counts its
steps into the same progress record instead, so ``global_step``, ``max_steps`` and the loop state of
checkpoints are what they would be with one ``optimizer.step()`` per minibatch.
"""

from __future__ import annotations

import lightning.pytorch as L


def steps_left(trainer: L.Trainer | None) -> int | None:
    """Optimiser steps left before ``trainer.max_steps`` (None: no step limit, or no trainer)."""
    if trainer is None or trainer.max_steps is None or trainer.max_steps < 0:
        return None
    return max(int(trainer.max_steps) - int(trainer.global_step), 0)


def count_optimizer_steps(trainer: L.Trainer | None, n: int) -> None:
    """Record ``n`` optimiser steps taken, as ``n`` calls of ``LightningOptimizer.step`` would."""
    if trainer is None or n <= 0:
        return
    progress = trainer.fit_loop.epoch_loop.manual_optimization.optim_step_progress
    for tracker in (progress.total, progress.current):
        tracker.ready += n
        tracker.completed += n


def dump_checkpoint(trainer: L.Trainer) -> dict:
    """What ``trainer.save_checkpoint`` writes, as a dictionary (weights, hyper-parameters, loops, callbacks)."""
    return trainer._checkpoint_connector.dump_checkpoint(weights_only=False)
