"""The fast training path changes speed only: blocks of minibatches, stepped several at a time.

The reference for the fused calls (``member_step.member_steps``, compiled as one ``scan``) is the
group stepping one minibatch per call, as it did before: ``step_chunks`` with ``per_call=1``. Eager,
the two run the same arithmetic in the same order (equal exactly); compiled, the scan's graph
orders reductions as inductor chooses, so they agree to float32 rounding (the tolerance of
``tests/test_member_step.py``, which holds the single step against ``torch.optim.Adam``).
"""

from __future__ import annotations

import functools
import os
import shutil

import pytest
import torch
from helpers.configs import run

from pgnn.modules import member_group
from pgnn.modules.member_group import MemberGroup
from pgnn.modules.member_settings import MemberSpec
from pgnn.modules.member_step import MemberStep
from pgnn.modules.step_chunks import step_chunks

B = 16
needs_compiler = pytest.mark.skipif(
    shutil.which(os.environ.get("CXX", "g++")) is None, reason="no C++ compiler for torch.compile's CPU backend"
)
CONSTANT = {"_target_": "pgnn.modules.lambda_rules.Constant", "value": 20.0}
ANNEALING = {"_target_": "pgnn.modules.lambda_rules.Annealing", "start": 10.0, "alpha": 0.1, "update_every": 25}
RELOBRALO = {"_target_": "pgnn.modules.lambda_rules.ReLoBRaLo", "start": 10.0, "alpha": 0.999, "temperature": 0.1}
SPECS = [  # an FFNN, a probed annealing member (probe every 25 steps), a ReLoBRaLo one, a squared second-order one
    MemberSpec(use_penalty=False, seed=0),
    MemberSpec(use_penalty=True, lambda_schedule=ANNEALING, seed=1),
    MemberSpec(use_penalty=True, lambda_schedule={**RELOBRALO, "expected_rho": 0.9}, seed=2),
    MemberSpec(use_penalty=True, penalty="squared_hinge", second_order=True, lambda_schedule=CONSTANT, seed=3),
]


def test_step_chunks_by_hand():
    # 61 steps (the last one short), probes before steps 25 and 50 (block indices 24 and 49)
    calls = step_chunks(60 * B + 5, B, done=0, probe_every=25, per_call=16)
    expected = [(0, 16, False), *[(i, 1, False) for i in range(16, 24)], (24, 16, True)]
    expected += [(i, 1, False) for i in range(40, 49)] + [(49, 1, True)] + [(i, 1, False) for i in range(50, 61)]
    assert calls == expected
    # a block later in the run: steps 491 … 554, the probe before step 500 (index 9)
    calls = step_chunks(64 * B, B, done=490, probe_every=500, per_call=16)
    assert calls == [*[(i, 1, False) for i in range(9)], (9, 16, True), (25, 16, False), (41, 16, False)] + [
        (i, 1, False) for i in range(57, 64)
    ]
    assert step_chunks(64 * B, B, done=0, probe_every=None) == [(i, 16, False) for i in (0, 16, 32, 48)]


def _rows(k: int, n: int, seed: int, structure: str | None) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    rows = {
        "x": torch.randn(k, n, 25, generator=g),
        "y": torch.randn(k, n, 7, generator=g),
        "u": torch.nn.functional.normalize(torch.randn(k, n, 3, generator=g), dim=-1),
        "jc": torch.randn(k, n, 3, 7, generator=g) * 0.3,
        "phi": (torch.rand(k, n, generator=g) < 0.5).float(),
        "jdot_qd": torch.randn(k, n, 3, generator=g),
    }
    if structure is not None:
        rows["prior_qdd"] = torch.randn(k, n, 7, generator=g)
        rows["minv_jct"] = torch.randn(k, n, 7, 3, generator=g) * 0.1
    return rows


def _group(specs, *, compile_step: bool, structure: str | None = None) -> MemberGroup:
    net = {"_target_": "pgnn.modules.networks.MLP", **({"out_dim": 3} if structure == "contact_force" else {})}
    group = MemberGroup(net=net, members=specs, optimizer={"lr": 1e-3}, batch_size=B, structure=structure)
    group.normaliser.y_std.copy_(torch.linspace(0.5, 30.0, 7))
    group.step = MemberStep(compile=compile_step)
    return group


def _train(group: MemberGroup, blocks, monkeypatch, *, per_call: int, stop: tuple[int, ...] = ()) -> list:
    """Epoch 0 on ``blocks[0]``; then members ``stop`` stop and epoch 1 runs ``blocks[1:]``."""
    with monkeypatch.context() as patch:
        patch.setattr(member_group, "step_chunks", functools.partial(step_chunks, per_call=per_call))
        metrics = []
        for epoch, epoch_blocks in enumerate((blocks[:1], blocks[1:])):
            if epoch == 1:
                group.stop_members(stop)
            group.on_train_epoch_start()
            for i, block in enumerate(epoch_blocks):
                group.training_step(block, i)
            metrics.append(group.epoch_train_metrics())
    return metrics


def _state(group: MemberGroup) -> dict[str, torch.Tensor]:
    return {key: value.clone() for key, value in group.state_dict().items()}


@pytest.mark.parametrize("structure", [None, "contact_force"])
def test_fused_eager_steps_are_the_one_step_calls_exactly(monkeypatch, structure):
    specs = SPECS if structure is None else SPECS[:2]
    k = len(specs)
    blocks = [_rows(k, 60 * B + 5, seed, structure) for seed in (0, 1)]  # epoch 1 after a stop
    fused, single = (_group(specs, compile_step=False, structure=structure) for _ in range(2))
    stop = (1, 2) if structure is None else (1,)  # compacted to 2 of 4 members; in the pair, one steps alone
    got = _train(fused, blocks, monkeypatch, per_call=16, stop=stop)
    want = _train(single, blocks, monkeypatch, per_call=1, stop=stop)
    assert got == want  # per-member loss sums, probe cosines, λ, first non-finite step
    a, b = _state(fused), _state(single)
    assert all(torch.equal(a[key], b[key]) for key in b), [key for key in b if not torch.equal(a[key], b[key])]
    assert float(fused.adam_step[0]) == 61 * 2 and float(fused.adam_step[1]) == 61  # member 1 stopped after epoch 0


@needs_compiler
def test_fused_compiled_steps_match_the_one_step_calls(monkeypatch):
    blocks = [_rows(len(SPECS), 60 * B + 5, 0, None)]  # one epoch: a 16-step graph, a 1-step graph
    fused, eager = _group(SPECS, compile_step=True), _group(SPECS, compile_step=False)
    (got,) = _train(fused, blocks, monkeypatch, per_call=16)[:1]
    (want,) = _train(eager, blocks, monkeypatch, per_call=1)[:1]
    assert fused.step.kind == "compiled" and fused.step.compile_seconds > 0
    a, b = _state(fused), _state(eager)
    for key, expected in b.items():
        atol = 1e-5 * float(expected.abs().max()) if expected.is_floating_point() else 0
        torch.testing.assert_close(a[key], expected, rtol=1e-5, atol=atol, msg=lambda m, key=key: f"{key}: {m}")
    assert got[1] == want[1] == [None] * len(SPECS)
    for mine, theirs in zip(got[0], want[0], strict=True):
        assert mine.keys() == theirs.keys()
        for name, value in theirs.items():
            assert mine[name] == pytest.approx(value, rel=1e-5, abs=1e-7), name


def _metrics(results: dict) -> tuple:
    return results["test"]["mse"], results["test"]["violation_rate"], results["best_val_mse"]


def test_blocks_of_minibatches_train_exactly_like_one_minibatch_per_step(tmp_path, data_dir):
    one, _ = run(tmp_path / "one", data_dir, "data.steps_per_block=1")
    block, objects = run(tmp_path / "block", data_dir, "data.steps_per_block=7")
    assert _metrics(one) == _metrics(block)
    # Adam stepped once per 16 samples either way
    assert int(objects["module"].adam_step[0]) == 2 * -(-block["n_samples"]["train"] // 16)
