"""λ_IMP schedules (pure: epoch -> λ) and the callback that applies one each epoch.

A new schedule is one small class here with ``__call__(epoch) -> float`` and one YAML
file in ``conf/lambda_schedule/`` whose ``_target_`` points at it.
"""

from __future__ import annotations

import math

import lightning.pytorch as L

from pgnn.errors import ConfigError


def _check_non_negative(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value) or value < 0:
        raise ConfigError(f"lambda_schedule.{name} = {value} is invalid: must be a finite number >= 0")
    return value


def _check_count(name: str, value: int) -> int:
    if int(value) != value or value < 0:
        raise ConfigError(f"lambda_schedule.{name} = {value} is invalid: must be an integer >= 0 (epochs)")
    return int(value)


class Constant:
    """λ(e) = value (paper: 50, fixed throughout)."""

    def __init__(self, *, value: float = 50.0) -> None:
        self.value = _check_non_negative("value", value)

    def __call__(self, epoch: int) -> float:
        return self.value


class Warm:
    """Warm start (Elhamod et al.): λ(e) = max(floor, start * gamma^e), high early and decaying to a floor."""

    def __init__(self, *, start: float = 500.0, floor: float = 50.0, gamma: float = 0.9) -> None:
        self.start = _check_non_negative("start", start)
        self.floor = _check_non_negative("floor", floor)
        self.gamma = float(gamma)
        if not 0 < self.gamma <= 1:
            raise ConfigError(f"lambda_schedule.gamma = {gamma} is invalid: must be in (0, 1]")
        if self.floor > self.start:
            raise ConfigError(f"lambda_schedule.floor = {floor} is invalid: must be <= lambda_schedule.start = {start}")

    def __call__(self, epoch: int) -> float:
        return max(self.floor, self.start * self.gamma**epoch)


class Cold:
    """Cold start: λ = 0 for ``off_epochs`` epochs, then a linear ramp over ``ramp_epochs`` up to ``value``."""

    def __init__(self, *, value: float = 50.0, off_epochs: int = 10, ramp_epochs: int = 10) -> None:
        self.value = _check_non_negative("value", value)
        self.off_epochs = _check_count("off_epochs", off_epochs)
        self.ramp_epochs = _check_count("ramp_epochs", ramp_epochs)

    def __call__(self, epoch: int) -> float:
        if epoch < self.off_epochs:
            return 0.0
        if self.ramp_epochs == 0:
            return self.value
        return self.value * min(1.0, (epoch - self.off_epochs + 1) / self.ramp_epochs)


class LambdaSchedules(L.Callback):
    """Sets each member's λ from its own ``schedule(epoch)`` at the start of every training epoch.

    Stateless: λ depends only on the epoch, so a resumed run continues the same schedule. A
    member without the penalty (FFNN) has no schedule (None) and λ = 0, which its loss ignores.
    Each member logs its λ as ``train/lambda`` with its epoch aggregates.
    """

    def __init__(self, schedules) -> None:
        self.schedules = list(schedules)

    def values(self, epoch: int) -> list[float]:
        return [float(s(epoch)) if s is not None else 0.0 for s in self.schedules]

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        pl_module.set_lambdas(self.values(trainer.current_epoch))
