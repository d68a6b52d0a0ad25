"""Each member's end of an epoch: its metrics to its own loggers, early stopping, checkpoints, failure.

One ``Members`` callback serves a whole group (a single run is a group of one). Per member it
keeps what Lightning's ``EarlyStopping`` and ``ModelCheckpoint`` keep for one run (best value and
epoch, epochs since the best, the epoch it stopped at, the best checkpoint's path) and applies
the same rules: an epoch improves when the monitored value is below (``mode: max``: above) the
best by more than ``min_delta``; a member stops once ``patience`` epochs in a row have not
improved. A member whose training loss or monitored value is not finite fails: it stops, and its
run ends with ``NonFiniteLossError`` while the others go on. A stopped or failed member's
weights no longer change (``MemberGroup.stop_members``); the group ends when no member is left.

Checkpoints are written in pgnn's one format (a checkpoint of a ``MemberGroup`` of one member, what a
plain Trainer writes for a single run; ``pgnn.modules.checkpoint``) into each member's own directory:
``<filename>.ckpt`` (the best epoch's weights; replaced when it improves) and ``last.ckpt`` every
epoch, for every member, so that all of a group's ``last.ckpt`` files agree on the epoch and the
group can be resumed from them (``pgnn.modules.checkpoint.merge_member_checkpoints``).
"""

from __future__ import annotations

import logging
import math
import os
import pathlib
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import lightning.pytorch as L

from pgnn.modules.checkpoint import member_checkpoint, write_checkpoint
from pgnn.modules.lightning_compat import dump_checkpoint

log = logging.getLogger(__name__)

LAST = "last.ckpt"


@dataclass(frozen=True)
class StoppingRule:
    """``callbacks.early_stopping``: monitor, mode, patience, min_delta."""

    monitor: str = "val/mse"
    mode: str = "min"
    patience: int | None = 20  # None: no early stopping
    min_delta: float = 0.0

    def improves(self, value: float, best: float | None) -> bool:
        if best is None:
            return True
        return value < best - self.min_delta if self.mode == "min" else value > best + self.min_delta


@dataclass(frozen=True)
class CheckpointRule:
    """``callbacks.model_checkpoint``: filename (``best-{epoch:03d}``), monitor, mode, save_last."""

    filename: str = "best-{epoch:03d}"
    monitor: str = "val/mse"
    mode: str = "min"
    save_last: bool = True


@dataclass
class MemberRecord:
    """One member's early-stopping and checkpoint state (saved in its checkpoints)."""

    best_score: float | None = None  # of the stopping rule's monitor
    best_epoch: int | None = None
    wait: int = 0  # epochs since the best
    stopped_epoch: int | None = None  # 0-based epoch after which it stopped early
    checkpoint_score: float | None = None  # of the checkpoint rule's monitor
    checkpoint_epoch: int | None = None
    best_path: str | None = None
    failure: str | None = None  # why it failed (non-finite loss or value)
    epochs_run: int = 0

    @property
    def finished(self) -> bool:
        return self.stopped_epoch is not None or self.failure is not None


@dataclass
class MemberIO:
    """Where one member writes: its checkpoint directory, its loggers, its name in log lines."""

    checkpoint_dir: pathlib.Path | None
    loggers: list = field(default_factory=list)
    name: str = ""


class Members(L.Callback):
    """Per-member early stopping, checkpoints and metric logging of a ``MemberGroup``.

    Args:
        io: Each member's directories and loggers.
        stopping: The early-stopping rule (None: train to the epoch cap).
        checkpointing: The checkpoint rule (None: no checkpoints).
    """

    def __init__(
        self, *, io: Sequence[MemberIO], stopping: StoppingRule | None, checkpointing: CheckpointRule | None
    ) -> None:
        self.io = list(io)
        self.stopping = stopping
        self.checkpointing = checkpointing
        self.records = [MemberRecord() for _ in io]
        self.last_metrics: list[dict[str, float]] = [{} for _ in io]

    @property
    def state_key(self) -> str:
        return "pgnn.Members"

    def state_dict(self) -> dict[str, Any]:
        return {"members": [asdict(r) for r in self.records]}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        members = state_dict["members"]
        if len(members) != len(self.records):
            raise ValueError(f"checkpoint holds {len(members)} members, the group has {len(self.records)}")
        self.records = [MemberRecord(**m) for m in members]

    def on_train_start(self, trainer: L.Trainer, pl_module) -> None:
        # after a resume the records say who has stopped: they stay as they are
        pl_module.stop_members(self._finished())
        if len(self._finished()) == len(self.records):
            trainer.should_stop = True

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module) -> None:
        epoch = trainer.current_epoch
        train_metrics, bad_steps = pl_module.epoch_train_metrics()
        improved_checkpoint = []
        for k, record in enumerate(self.records):
            if record.finished:  # stopped before this epoch: the group did not step it
                continue
            metrics = {**train_metrics[k], **pl_module.val_metrics[k]}
            self.last_metrics[k] = metrics
            record.epochs_run = epoch + 1
            for logger in self.io[k].loggers:
                logger.log_metrics(metrics, step=epoch)
            failure = self._failure(epoch, bad_steps[k], metrics, steps=pl_module.steps_per_epoch)
            if failure is not None:
                record.failure = failure
                log.error("%s failed: %s", self.io[k].name, failure)
                continue
            if self.checkpointing is not None:
                value = metrics[self.checkpointing.monitor]
                rule = StoppingRule(monitor=self.checkpointing.monitor, mode=self.checkpointing.mode, patience=None)
                if rule.improves(value, record.checkpoint_score):
                    record.checkpoint_score, record.checkpoint_epoch = value, epoch
                    improved_checkpoint.append(k)
            if self.stopping is not None:
                value = metrics[self.stopping.monitor]
                if self.stopping.improves(value, record.best_score):
                    record.best_score, record.best_epoch, record.wait = value, epoch, 0
                else:
                    record.wait += 1
                    if self.stopping.patience is not None and record.wait >= self.stopping.patience:
                        record.stopped_epoch = epoch
                        if len(self.records) > 1:
                            log.info(
                                "%s stopped early after epoch %d (best %s %.4g at epoch %d)",
                                self.io[k].name,
                                epoch + 1,
                                self.stopping.monitor,
                                record.best_score,
                                (record.best_epoch or 0) + 1,
                            )
        pl_module.stop_members(self._finished())
        self._write_checkpoints(trainer, pl_module, improved_checkpoint, epoch)
        if len(self._finished()) == len(self.records):
            trainer.should_stop = True

    def _finished(self) -> list[int]:
        """The members that have stopped early or failed."""
        return [k for k, r in enumerate(self.records) if r.finished]

    def _failure(self, epoch: int, bad_step: int | None, metrics: dict[str, float], *, steps: int) -> str | None:
        if bad_step is not None:
            return (
                f"training loss became non-finite at epoch {epoch}, step {bad_step} of the epoch "
                f"({steps} steps an epoch); training stopped, no results were written"
            )
        for key in ("val/mse", *(r.monitor for r in (self.stopping, self.checkpointing) if r is not None)):
            if key in metrics and not math.isfinite(metrics[key]):
                return f"{key} is not finite after epoch {epoch}; training stopped, no results were written"
        return None

    def _write_checkpoints(self, trainer: L.Trainer, pl_module, improved: list[int], epoch: int) -> None:
        if self.checkpointing is None:
            return
        best_paths, replaced = {}, {}
        for k in improved:
            if self.io[k].checkpoint_dir is not None:
                best_paths[k] = self.io[k].checkpoint_dir / f"{self.checkpointing.filename.format(epoch=epoch)}.ckpt"
                replaced[k] = self.records[k].best_path
                self.records[k].best_path = str(best_paths[k])
        # what Lightning puts into a checkpoint of the group (loops, callbacks, this state): split per member
        group = dump_checkpoint(trainer)
        for k, io in enumerate(self.io):
            if io.checkpoint_dir is None or self.records[k].failure is not None:
                continue
            ckpt = member_checkpoint(group, k, self.state_key)
            if k in best_paths:
                write_checkpoint(ckpt, best_paths[k])
                if replaced[k] and os.path.abspath(replaced[k]) != os.path.abspath(best_paths[k]):
                    pathlib.Path(replaced[k]).unlink(missing_ok=True)
            if self.checkpointing.save_last:
                write_checkpoint(ckpt, io.checkpoint_dir / LAST)
