"""The fast training path changes speed only: blocks of minibatches."""

from __future__ import annotations

from helpers.configs import run


def _metrics(results: dict) -> tuple:
    return results["test"]["mse"], results["test"]["violation_rate"], results["best_val_mse"]


def test_blocks_of_minibatches_train_exactly_like_one_minibatch_per_step(tmp_path, data_dir):
    one, _ = run(tmp_path / "one", data_dir, "data.steps_per_block=1")
    block, objects = run(tmp_path / "block", data_dir, "data.steps_per_block=7")
    assert _metrics(one) == _metrics(block)
    # Adam stepped once per 16 samples either way
    assert int(objects["module"].adam_step[0]) == 2 * -(-block["n_samples"]["train"] // 16)
