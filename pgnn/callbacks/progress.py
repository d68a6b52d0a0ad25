"""One log line per epoch: the epoch's metrics and how long the run may still take.

Lightning's progress bar counts the batches of one epoch; it cannot say how many epochs
early stopping will run. This callback logs (Python ``logging``, so Hydra's ``train.log``
holds it too) after each epoch's bookkeeping is done, i.e. after each member's early stopping
and checkpointing have seen the epoch: the epoch number and cap, train and validation
metrics, the best validation MSE so far and its epoch, the time per epoch, and two
estimates of the remaining time: the soonest early stopping can end the run (if the
validation MSE does not improve again) and the cap.

Compiling is left out of the time per epoch: the module's ``compile_seconds`` (seconds its
training step has spent compiling so far, ``MemberGroup.compile_seconds``) is read at the start
and end of every epoch, the difference is taken off that epoch's duration and the line says
"compiling took N s". The first epoch of a compiled run (its first graph, cold: about half a
minute on a 2-core machine) and the epochs where stopped members shrink the group (a graph per
new group size) would otherwise read as the speed of every epoch to come.
"""

from __future__ import annotations

import logging
import math
import time

import lightning.pytorch as L

log = logging.getLogger(__name__)

_SHOWN = (  # (metric, label), in this order, when logged
    ("train/loss", "loss"),
    ("train/mse", "train mse"),
    ("train/l_imp", "L_IMP"),
    ("val/mse", "val mse"),
    ("val/violation_rate", "val violation rate"),
    ("train/lambda", "λ"),
)
_RECENT_EPOCHS = 5  # epochs averaged for the time per epoch
_COMPILE_SHOWN_S = 0.5  # an epoch's compiling is named on its line from this many seconds


def compile_seconds(module: L.LightningModule) -> float:
    """Seconds ``module``'s training step has spent compiling so far (its ``compile_seconds``; 0 without one)."""
    value = getattr(module, "compile_seconds", None)
    return float(value) if value is not None else 0.0


def format_duration(seconds: float) -> str:
    """``< 1 s``, ``42 s``, ``3 min 05 s``, ``2 h 07 min``."""
    if not math.isfinite(seconds):
        return "?"
    if seconds < 0.5:
        return "< 1 s"
    seconds = round(seconds)
    if seconds < 60:
        return f"{seconds} s"
    minutes, seconds = divmod(seconds, 60)
    if minutes < 60:
        return f"{minutes} min {seconds:02d} s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours} h {minutes:02d} min"


def _epochs(count: int) -> str:
    return f"{count} epoch" if count == 1 else f"{count} epochs"


def remaining_epochs(
    *, epochs_done: int, max_epochs: int, patience: int | None, epochs_since_best: int | None
) -> tuple[int | None, int]:
    """(soonest, latest) number of epochs still to run.

    Args:
        epochs_done: Epochs finished so far.
        max_epochs: The cap (``trainer.max_epochs``).
        patience: Early stopping's patience, None without early stopping.
        epochs_since_best: Epochs since the monitored metric last improved (early stopping's wait count).

    Returns:
        soonest: epochs until early stopping fires if the metric never improves again (None without it);
        latest: epochs until the cap.
    """
    latest = max(max_epochs - epochs_done, 0)
    if patience is None or epochs_since_best is None:
        return None, latest
    return min(max(patience - epochs_since_best, 0), latest), latest


class ProgressLog(L.Callback):
    """Logs each finished epoch (metrics, best so far, time per epoch, remaining time) and the end of fitting.

    Comes after ``members`` in the trainer's callbacks: it reports what that callback decided about
    the epoch. A group of several members gets one line per epoch for all of them (how many are
    still training, the spread of their validation MSE) and a line for each member that stops.

    Args:
        members: The group's ``pgnn.callbacks.members.Members``.
    """

    def __init__(self, *, members) -> None:
        self.members = members
        self._fit_start: float | None = None
        self._epoch_start: float | None = None
        self._durations: list[float] = []  # each epoch's wall time less its compiling
        self._compiled_before = 0.0
        self._compiled_in_epoch = 0.0

    def on_fit_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._fit_start = time.perf_counter()
        stopper = self.members.stopping
        stopping = (
            f"early stopping on {stopper.monitor} with patience {stopper.patience}" if stopper else "no early stopping"
        )
        parts = getattr(trainer.datamodule, "parts", {})
        samples = f"{parts['train']['x'].shape[0]} training samples" if "train" in parts else "the training samples"
        group = f", {len(self.members.records)} members trained together" if len(self.members.records) > 1 else ""
        log.info("training: up to %d epochs (%s), each over %s%s", trainer.max_epochs, stopping, samples, group)

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._epoch_start = time.perf_counter()
        self._compiled_before = compile_seconds(pl_module)

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._compiled_in_epoch = max(compile_seconds(pl_module) - self._compiled_before, 0.0)
        if self._epoch_start is not None:
            elapsed = time.perf_counter() - self._epoch_start
            self._durations.append(max(elapsed - self._compiled_in_epoch, 0.0))
        self._report(trainer)

    def on_fit_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        total = time.perf_counter() - self._fit_start if self._fit_start is not None else float("nan")
        records = self.members.records
        stopped = sum(r.stopped_epoch is not None for r in records)
        failed = sum(r.failure is not None for r in records)
        if len(records) == 1:
            why = "early stopping" if stopped else "it failed" if failed else "the epoch cap or an interruption"
        else:
            why = f"{stopped} of {len(records)} members stopped early, {failed} failed"
        log.info("training ended after %d epochs in %s (%s)", trainer.current_epoch, format_duration(total), why)

    def _report(self, trainer: L.Trainer) -> None:
        epoch = trainer.current_epoch
        records = self.members.records
        training = [k for k, r in enumerate(records) if not r.finished]
        recent = self._durations[-_RECENT_EPOCHS:]
        per_epoch = sum(recent) / len(recent) if recent else float("nan")
        parts = [f"epoch {epoch + 1}/{trainer.max_epochs}"]
        if len(records) == 1:
            metrics = self.members.last_metrics[0]
            parts += [f"{label} {float(metrics[key]):.4g}" for key, label in _SHOWN if key in metrics]
            best = records[0].checkpoint_score if records[0].checkpoint_score is not None else records[0].best_score
            if best is not None:
                parts.append(f"best val {best:.4g}")
        else:
            parts.append(f"{len(training)} of {len(records)} members training")
            values = sorted(self.members.last_metrics[k]["val/mse"] for k in training if self.members.last_metrics[k])
            if values:
                parts.append(f"val mse {values[0]:.4g} … {values[len(values) // 2]:.4g} … {values[-1]:.4g}")
        parts.append(f"{format_duration(per_epoch) if per_epoch >= 1 else f'{per_epoch:.2f} s'}/epoch")
        if self._compiled_in_epoch >= _COMPILE_SHOWN_S:
            parts.append(f"compiling took {format_duration(self._compiled_in_epoch)} (not counted)")
        if training:
            stopper = self.members.stopping
            estimates = [
                remaining_epochs(
                    epochs_done=epoch + 1,
                    max_epochs=trainer.max_epochs,
                    patience=stopper.patience if stopper is not None else None,
                    epochs_since_best=records[k].wait if stopper is not None else None,
                )
                for k in training
            ]
            latest = estimates[0][1]
            soonest = None if any(s is None for s, _ in estimates) else max(s for s, _ in estimates)
            if soonest is not None and soonest < latest:
                parts.append(
                    f"remaining: {format_duration(soonest * per_epoch)} if val stops improving "
                    f"({_epochs(soonest)}), at most {format_duration(latest * per_epoch)} ({_epochs(latest)})"
                )
            else:
                parts.append(f"remaining: at most {format_duration(latest * per_epoch)} ({_epochs(latest)})")
        log.info(", ".join(parts))
