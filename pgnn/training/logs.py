"""What training says in the log (console and ``train.log``) before it trains, and where Lightning's lines go."""

from __future__ import annotations

import logging

from pgnn.data.datamodule import ContactDataModule
from pgnn.training.job import Member

log = logging.getLogger(__name__)


def log_lightning_through_hydra() -> None:
    """Send Lightning's log records to the handlers Hydra configured (console and the run's ``train.log``).

    Lightning gives its loggers handlers of their own (and stops propagation) when it is imported
    before logging is configured, which ``python -m pgnn.train`` always does: its lines were
    printed twice and missing from ``train.log``.
    """
    for name in ("lightning", "lightning.pytorch", "lightning.fabric"):
        lightning_log = logging.getLogger(name)
        lightning_log.handlers.clear()
        lightning_log.propagate = True


def log_run(m: Member) -> None:
    """The line that starts a run's log: what it trains and tests on, its model, λ schedule and seed."""
    log.info(
        "run: scenario %s (train %s, test %s), model %s, λ schedule %s, seed %s -> %s",
        m.cfg.scenario.name,
        ", ".join(m.cfg.scenario.train),
        ", ".join(m.cfg.scenario.test),
        m.cfg.model.name,
        m.cfg.lambda_schedule.name if m.cfg.model.use_penalty else "none",
        m.cfg.seed,
        m.out_dir,
    )


def log_data(datamodule: ContactDataModule) -> None:
    """Where each env's data came from, and the samples of each part of the split (after ``setup``)."""
    for name, dataset in datamodule.datasets.items():
        log.info("data: %s (%d samples) from %s", name, len(dataset.arrays["t"]), dataset.path)
    log.info("split: %s samples", ", ".join(f"{part} {int(t['x'].shape[0])}" for part, t in datamodule.parts.items()))
