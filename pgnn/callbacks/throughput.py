"""Training throughput: samples per second over the training part of each epoch (validation excluded)."""

from __future__ import annotations

import time

import lightning.pytorch as L
import torch


class Throughput(L.Callback):
    """Times training batches from epoch start to the first validation (or epoch end) and counts samples.

    Samples are counted per member: a group of K members trains K times as many member-samples.
    """

    def __init__(self) -> None:
        self.seconds = 0.0
        self.samples = 0
        self.epoch_rates: list[float] = []  # samples/s of each epoch's training part
        self._t0: float | None = None
        self._epoch_samples = 0

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._t0 = time.perf_counter()
        self._epoch_samples = 0

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx: int) -> None:
        rows = int(batch["x"].shape[-2])  # samples each member of the group stepped through
        self.samples += rows
        self._epoch_samples += rows

    def _stop(self, pl_module: L.LightningModule) -> None:
        if self._t0 is not None:
            if pl_module.device.type == "cuda":  # count queued kernels in this epoch's time
                torch.cuda.synchronize(pl_module.device)
            elapsed = time.perf_counter() - self._t0
            self.seconds += elapsed
            self.epoch_rates.append(self._epoch_samples / elapsed if elapsed > 0 else float("nan"))
            self._t0 = None

    def on_validation_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.training:
            self._stop(pl_module)

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._stop(pl_module)

    @property
    def samples_per_second(self) -> float:
        return self.samples / self.seconds if self.seconds > 0 else float("nan")
