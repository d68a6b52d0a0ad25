"""The fast training path changes speed only: blocks of minibatches and the plain backward call."""

from __future__ import annotations

from test_train import run

import pgnn.modules.dynamics_module as dynamics_module


def _metrics(results: dict) -> tuple:
    return results["test"]["mse"], results["test"]["violation_rate"], results["best_val_mse"]


def test_blocks_of_minibatches_train_exactly_like_one_minibatch_per_step(tmp_path, data_dir):
    one, _ = run(tmp_path / "one", data_dir, "data.steps_per_block=1")
    block, objects = run(tmp_path / "block", data_dir, "data.steps_per_block=7")
    assert _metrics(one) == _metrics(block)
    # the optimiser stepped once per 16 samples either way
    assert objects["trainer"].global_step == 2 * -(-block["n_samples"]["train"] // 16)


def test_plain_backward_is_used_on_cpu_and_matches_lightning_manual_backward(tmp_path, data_dir, monkeypatch):
    plain, objects = run(tmp_path / "plain", data_dir)
    assert objects["module"]._plain_backward is True
    monkeypatch.setattr(dynamics_module, "_PLAIN_BACKWARD_PRECISIONS", set())
    lightning_path, objects = run(tmp_path / "manual", data_dir)
    assert objects["module"]._plain_backward is False
    assert _metrics(plain) == _metrics(lightning_path)
