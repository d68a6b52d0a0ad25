"""The fast training path changes speed only: blocks of minibatches."""

from __future__ import annotations

import pytest
import torch
from helpers.configs import run

from pgnn.modules.minibatches import minibatches


def _metrics(results: dict) -> tuple:
    return results["test"]["mse"], results["test"]["violation_rate"], results["best_val_mse"]


def test_blocks_of_minibatches_train_exactly_like_one_minibatch_per_step(tmp_path, data_dir):
    one, _ = run(tmp_path / "one", data_dir, "data.steps_per_block=1")
    block, objects = run(tmp_path / "block", data_dir, "data.steps_per_block=7")
    assert _metrics(one) == _metrics(block)
    # Adam stepped once per 16 samples either way
    assert int(objects["module"].adam_step[0]) == 2 * -(-block["n_samples"]["train"] // 16)


@pytest.mark.parametrize("rows", [48, 50, 7])
def test_a_blocks_minibatches_are_its_consecutive_slices_each_contiguous(rows):
    block = {
        "x": torch.randn(4, rows, 25, dtype=torch.float64),
        "jc": torch.randn(4, rows, 3, 7),
        "phi": torch.rand(4, rows),
    }
    batches = minibatches(block, 16)
    starts = list(range(0, rows, 16))
    assert len(batches) == len(starts)
    for batch, start in zip(batches, starts, strict=True):
        for key, value in block.items():
            expected = value[:, start : start + 16]
            assert batch[key].shape == expected.shape and batch[key].dtype == value.dtype
            assert batch[key].is_contiguous() and torch.equal(batch[key], expected)
