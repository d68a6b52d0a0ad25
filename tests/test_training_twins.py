"""Training twins: members that take exactly the same optimiser steps (``residual`` and ``residual_wall`` of one seed)
are stepped once; the other gets its twin's state after each block, and is stepped itself once its twin stops.

Checked against ``torch.optim.Adam`` on independent networks (``tests/helpers/adam_reference.py``) and the
compaction rule on hand-worked cases; on real runs, ``residual`` and ``residual_wall`` of one group each against
its run alone in tests/test_wall.py.
"""

from __future__ import annotations

import pytest
import torch
from helpers.adam_reference import (
    VARIANTS,
    B,
    assert_member_is,
    group_of,
    needs_compiler,
    reference_steps,
    rows_of,
)

from pgnn.modules import compaction
from pgnn.modules.member_settings import MemberSpec, training_twins

T, F = True, False


def test_twins_are_members_whose_specs_differ_in_the_wall_alone_and_who_have_a_seed():
    schedule = {"_target_": "pgnn.modules.lambda_rules.Constant", "value": 50.0}
    specs = [
        MemberSpec(use_penalty=False, seed=0),  # residual, seed 0
        MemberSpec(use_penalty=False, seed=0, wall_hz=7.96),  # residual_wall, seed 0: trains as member 0
        MemberSpec(use_penalty=True, lambda_schedule=schedule, seed=0),  # residual_pgnn, seed 0
        MemberSpec(use_penalty=True, lambda_schedule=schedule, seed=0, wall_hz=7.96),  # its wall: as member 2
        MemberSpec(use_penalty=False, seed=1, wall_hz=7.96),  # residual_wall, seed 1: no residual seed 1 before it
        MemberSpec(use_penalty=False, seed=1),  # residual, seed 1: trains as member 4
        MemberSpec(use_penalty=False, seed=None),  # no seed: weights from the global RNG, nobody's twin
        MemberSpec(use_penalty=False, seed=None, wall_hz=7.96),
        MemberSpec(use_penalty=False, seed=0, wall_hz=3.0),  # another wall, seed 0: trains as member 0 too
    ]
    assert training_twins(specs) == [None, 0, None, 2, None, 4, None, None, 0]


@pytest.mark.parametrize(
    ("active", "twins", "shadows", "chosen"),
    [
        ([T] * 6, [None] * 6, [], None),  # nothing to save
        ([T, F, T, F, F], [None] * 5, [], [0, 2]),  # no twins: the active ones, a power of two
        ([T, T, T, F, F], [None] * 5, [], [0, 1, 2, 3]),  # padded with a stopped one to 4
        ([T] * 6, [None, 0, None, 2, None, 4], [(1, 0), (3, 2), (5, 4)], [0, 2, 4]),  # 3 of 6, exactly
        ([T] * 30, [None] * 20 + list(range(10)), [(20 + i, i) for i in range(10)], list(range(20))),  # the study's
        ([T, T, T, T, F], [None, 0, None, None, None], [(1, 0)], [0, 2, 3, 4]),  # 3, padded to 4 with a stopped one
        ([F, T, T, T, F, F], [None, 0, None, None, None, None], [], [1, 2, 3, 0]),  # the twin stopped: member stepped
        ([T, F, T, T, F, F], [None, 0, None, None, None, None], [], [0, 2, 3, 1]),  # the member stopped: as no twins
    ],
)
def test_which_members_are_stepped(active, twins, shadows, chosen):
    assert compaction.shadowed(active, twins) == shadows
    assert compaction.compaction(active, shadows) == chosen


@pytest.mark.parametrize("compile_step", [pytest.param(True, marks=needs_compiler), False], ids=["compiled", "eager"])
def test_a_twin_trains_as_its_own_network_with_torch_adam_also_after_its_twin_stops(compile_step):
    variants = [VARIANTS[1], VARIANTS[1], VARIANTS[0]]  # PGNN seed 3, its twin with a wall, FFNN seed 4
    group, nets = group_of(variants, compile_step=compile_step, seeds=[3, 3, 4], walls=[None, 7.96, None])
    assert group.twins == [None, 0, None]
    optimisers = [torch.optim.Adam(net.parameters(), lr=1e-3) for net in nets]
    data = [rows_of(8 * B + 5, seed=30), rows_of(8 * B + 5, seed=30), rows_of(8 * B + 5, seed=40)]  # twins: one order
    block = {key: torch.stack([d[key] for d in data]) for key in data[0]}
    group.set_lambdas([v[3] for v in variants])
    group.on_train_epoch_start()
    assert group._compact.tolist() == [0, 2]  # the twin is not stepped
    group.training_step(block, 0)
    for net, optimiser, rows, variant in zip(nets, optimisers, data, variants, strict=True):
        reference_steps(net, optimiser, rows, variant)
    for k in range(3):
        assert_member_is(group, k, nets[k], optimisers[k])
    metrics, _ = group.epoch_train_metrics()
    assert all(metrics[1][key] == metrics[0][key] for key in ("train/loss", "train/mse", "train/l_imp"))

    state = {k: v.clone() for k, v in group.state_dict().items() if not k.startswith("normaliser")}
    group.stop_members([0])  # its twin stopped early: the member goes on, stepped itself
    group.on_train_epoch_start()
    assert group._compact is None or 1 in group._compact.tolist()
    group.training_step(block, 1)
    for k in (1, 2):
        reference_steps(nets[k], optimisers[k], data[k], variants[k])
        assert_member_is(group, k, nets[k], optimisers[k])
    for key, before in state.items():  # the stopped twin kept exactly; the member moved on from it
        assert torch.equal(group.state_dict()[key][0], before[0]), key
        if key.startswith(("net.", "exp_avg", "adam_step")):
            assert not torch.equal(group.state_dict()[key][1], before[1]), key
