"""The callback that applies each member's λ_IMP schedule (``pgnn.modules.lambda_rules``) every epoch."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import lightning.pytorch as L


class LambdaSchedules(L.Callback):
    """Sets each member's λ from its own ``schedule(epoch)`` at the start of every training epoch.

    Stateless: λ depends only on the epoch, so a resumed run continues the same schedule. A
    member without the penalty (FFNN) has no schedule (None) and λ = 0, which its loss ignores.
    An adaptive schedule (``Annealing``, ``ReLoBRaLo``) sets only the first epoch's λ; the member
    then updates it itself (``MemberGroup``). Each member logs its λ as ``train/lambda`` with its
    epoch aggregates.
    """

    def __init__(self, schedules: Sequence[Callable[[int], float] | None]) -> None:
        self.schedules = list(schedules)

    def values(self, epoch: int) -> list[float]:
        """Each member's λ of its schedule at ``epoch`` (0 for a member without one)."""
        return [float(s(epoch)) if s is not None else 0.0 for s in self.schedules]

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        epoch = trainer.current_epoch
        values = self.values(epoch)
        if epoch > 0:  # an adaptive member's λ is its own from its first epoch on
            values = [None if getattr(s, "adaptive", None) else v for s, v in zip(self.schedules, values, strict=True)]
        pl_module.set_lambdas(values)
