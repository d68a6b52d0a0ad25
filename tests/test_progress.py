"""The remaining-time estimate of the per-epoch log line, on hand-worked cases."""

from __future__ import annotations

import logging
import math

import pytest

from pgnn.callbacks.progress import ProgressLog, format_duration, remaining_epochs


@pytest.mark.parametrize(
    ("done", "cap", "patience", "waited", "expected"),
    [
        (1, 1000, 20, 0, (20, 999)),  # just improved: 20 more epochs without improvement stop it
        (50, 1000, 20, 7, (13, 950)),  # 7 epochs since the best: 13 to go if it never improves
        (995, 1000, 20, 0, (5, 5)),  # the cap comes first
        (10, 1000, 20, 25, (0, 990)),  # over patience (stopping is due): nothing left
        (10, 100, None, None, (None, 90)),  # no early stopping: only the cap
        (120, 100, None, None, (None, 0)),
    ],
)
def test_remaining_epochs(done, cap, patience, waited, expected):
    assert remaining_epochs(epochs_done=done, max_epochs=cap, patience=patience, epochs_since_best=waited) == expected


@pytest.mark.parametrize(
    ("seconds", "text"),
    [(0.2, "< 1 s"), (42.4, "42 s"), (185, "3 min 05 s"), (7620, "2 h 07 min"), (math.nan, "?")],
)
def test_format_duration(seconds, text):
    assert format_duration(seconds) == text


class _Clock:
    """A stand-in for ``time.perf_counter`` that the test advances by hand."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def _progress_log():
    """A ``ProgressLog`` of one member without early stopping, and a trainer at epoch 0 of 100."""
    import types

    record = types.SimpleNamespace(finished=False, checkpoint_score=None, best_score=None, wait=0)
    members = types.SimpleNamespace(records=[record], last_metrics=[{"val/mse": 0.5}], stopping=None)
    trainer = types.SimpleNamespace(current_epoch=0, max_epochs=100)
    return ProgressLog(members=members), trainer


def test_compiling_is_left_out_of_the_time_per_epoch(monkeypatch, caplog):
    """Epoch 1: 40 s of which the step compiled for 30 s; epoch 2: 10 s. Both read 10 s/epoch (hand-worked)."""
    import types

    clock = _Clock()
    monkeypatch.setattr("pgnn.callbacks.progress.time.perf_counter", clock)
    progress, trainer = _progress_log()
    module = types.SimpleNamespace(compile_seconds=0.0)
    caplog.set_level(logging.INFO, logger="pgnn.callbacks.progress")
    lines = []
    for epoch, (elapsed, compiling) in enumerate([(40.0, 30.0), (10.0, 0.0)]):
        trainer.current_epoch = epoch
        progress.on_train_epoch_start(trainer, module)
        clock.now += elapsed
        module.compile_seconds += compiling
        caplog.clear()
        progress.on_train_epoch_end(trainer, module)
        lines.append(caplog.records[-1].getMessage())
    assert "10 s/epoch" in lines[0] and "compiling took 30 s (not counted)" in lines[0]
    assert "at most 16 min 30 s (99 epochs)" in lines[0]  # 99 x 10 s, not 99 x 40 s
    assert "10 s/epoch" in lines[1] and "compiling" not in lines[1]
    assert "at most 16 min 20 s (98 epochs)" in lines[1]


def test_a_module_without_compile_seconds_counts_the_whole_epoch(monkeypatch, caplog):
    import types

    clock = _Clock()
    monkeypatch.setattr("pgnn.callbacks.progress.time.perf_counter", clock)
    progress, trainer = _progress_log()
    caplog.set_level(logging.INFO, logger="pgnn.callbacks.progress")
    module = types.SimpleNamespace()
    progress.on_train_epoch_start(trainer, module)
    clock.now += 40.0
    progress.on_train_epoch_end(trainer, module)
    assert "40 s/epoch" in caplog.records[-1].getMessage()


def test_a_compiled_runs_first_epoch_line_names_its_compiling(tmp_path, data_dir, caplog):
    """A real compiled run: epoch 1 compiled the step's graph, so its line says so; epoch 2 compiled nothing."""
    import torch
    from helpers.configs import run

    torch._dynamo.reset()  # a graph another test compiled in this process would be reused, not compiled
    caplog.set_level(logging.INFO, logger="pgnn.callbacks.progress")
    results, objects = run(tmp_path / "run", data_dir, "trainer.max_epochs=2", "callbacks.early_stopping=null")
    assert results["training_step"]["kind"] == "compiled"
    lines = [r.getMessage() for r in caplog.records if r.getMessage().startswith("epoch ")]
    assert len(lines) == 2
    assert "compiling took" in lines[0] and "compiling" not in lines[1]
    module = objects["module"]
    # the first compiled call's wall time (results.json) is part of what the line left out
    assert module.compile_seconds >= results["training_step"]["compile_s"] > 0
