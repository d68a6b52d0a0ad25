"""``torch.optim.Adam`` on independent ``MLP`` networks: the reference a stacked member group's step is tested against
(tests/test_member_step.py, tests/test_training_twins.py).

The reference is written here independently of pgnn's loss code: each member an ``MLP`` of
``nn.Linear`` layers, its loss spelled out with ``einsum`` (MSE + λ · hinge or squared hinge on
in-contact samples, first or second order), ``loss.backward()`` and ``torch.optim.Adam``.
"""

from __future__ import annotations

import os
import shutil

import pytest
import torch

from pgnn.modules.member_group import MemberGroup
from pgnn.modules.member_settings import MemberSpec
from pgnn.modules.member_step import MemberStep
from pgnn.modules.networks import MLP

B, STEPS = 16, 60
# Inductor compiles the CPU graph with $CXX (default g++); without one only the fallback can be tested.
needs_compiler = pytest.mark.skipif(
    shutil.which(os.environ.get("CXX", "g++")) is None, reason="no C++ compiler for torch.compile's CPU backend"
)
# (use_penalty, penalty, second_order, λ): every variant a member can have, all in one group
VARIANTS = [
    (False, "hinge", False, 0.0),
    (True, "hinge", False, 50.0),
    (True, "hinge", True, 50.0),
    (True, "squared_hinge", False, 20.0),
    (True, "squared_hinge", True, 5.0),
]
Y_MEAN, Y_STD = torch.linspace(-2.0, 2.0, 7), torch.linspace(0.5, 30.0, 7)


def rows_of(n: int, seed: int) -> dict[str, torch.Tensor]:
    """Random samples in the data module's layout; about half in contact, half of those violating."""
    g = torch.Generator().manual_seed(seed)
    return {
        "x": torch.randn(n, 25, generator=g),
        "y": torch.randn(n, 7, generator=g),
        "u": torch.nn.functional.normalize(torch.randn(n, 3, generator=g), dim=1),
        "jc": torch.randn(n, 3, 7, generator=g) * 0.3,
        "phi": (torch.rand(n, generator=g) < 0.5).float(),
        "jdot_qd": torch.randn(n, 3, generator=g),
    }


def reference_loss(net: MLP, batch: dict, variant: tuple) -> torch.Tensor:
    use_penalty, penalty, second_order, lam = variant
    pred = net(batch["x"])
    loss = ((pred - batch["y"]) ** 2).mean()
    if use_penalty:
        qdd = pred * Y_STD + Y_MEAN
        a = torch.einsum("bij,bj->bi", batch["jc"], qdd) + (batch["jdot_qd"] if second_order else 0.0)
        s = (batch["u"] * a).sum(1)
        violation = torch.relu(-s) ** (2 if penalty == "squared_hinge" else 1)
        contact = batch["phi"] > 0.5
        loss = loss + lam * (violation * contact).sum() / contact.sum().clamp(min=1)
    return loss


def group_of(
    variants, *, compile_step: bool, seeds: list[int] | None = None, walls: list[float | None] | None = None
) -> tuple[MemberGroup, list[MLP]]:
    """A group of ``variants`` (member k's seed ``seeds[k]``, default k; its wall ``walls[k]``, default none) and
    each member's ``MLP`` made under its seed, with the same initial weights."""
    seeds = list(range(len(variants))) if seeds is None else seeds
    walls = [None] * len(variants) if walls is None else walls
    nets = []
    for seed in seeds:
        torch.manual_seed(seed)
        nets.append(MLP())
    constant = "pgnn.modules.lambda_rules.Constant"
    specs = [
        MemberSpec(
            use_penalty=v[0],
            penalty=v[1],
            second_order=v[2],
            lambda_schedule={"_target_": constant, "value": v[3]},
            seed=seed,
            wall_hz=wall,
        )
        for seed, wall, v in zip(seeds, walls, variants, strict=True)
    ]
    net_cfg = {"_target_": "pgnn.modules.networks.MLP"}
    group = MemberGroup(net=net_cfg, members=specs, optimizer={"lr": 1e-3}, batch_size=B)
    for k, net in enumerate(nets):  # the group made each member's net under its own seed: the same weights
        made = group.net.member_state_dict(k)
        assert all(torch.equal(made[name], value) for name, value in net.state_dict().items())
    group.normaliser.y_mean.copy_(Y_MEAN)
    group.normaliser.y_std.copy_(Y_STD)
    group.step = MemberStep(compile=compile_step)
    return group, nets


def assert_close(actual, expected, what=""):
    atol = 1e-5 * float(expected.detach().abs().max()) if expected.numel() else 0.0
    torch.testing.assert_close(actual, expected, rtol=1e-5, atol=atol, msg=lambda m: f"{what}: {m}")


def as_torch_adam(group: MemberGroup, k: int) -> tuple[dict[str, torch.Tensor], dict]:
    """Member ``k`` as one MLP's ``state_dict`` (``net.*``) and a ``torch.optim.Adam`` ``state_dict``."""
    state = {f"net.{key}": value for key, value in group.net.member_state_dict(k).items()}
    adam_state = {}
    for index, (stacked, _) in enumerate(group.net.member_parameter_names()):
        adam_state[index] = {
            "step": group.adam_step[k].detach().cpu().clone(),
            "exp_avg": group.net.member_layout(stacked, getattr(group, f"exp_avg_{stacked}")[k]).clone(),
            "exp_avg_sq": group.net.member_layout(stacked, getattr(group, f"exp_avg_sq_{stacked}")[k]).clone(),
        }
    return state, {"state": adam_state, "param_groups": [{"lr": group.adam.lr, "params": list(adam_state)}]}


def assert_member_is(group: MemberGroup, k: int, net: MLP, optimiser: torch.optim.Adam) -> None:
    state, adam = as_torch_adam(group, k)
    for name, p in net.state_dict().items():
        assert_close(state[f"net.{name}"], p, f"member {k} {name}")
    reference = optimiser.state_dict()
    assert adam["param_groups"][0]["lr"] == reference["param_groups"][0]["lr"]
    assert adam["state"].keys() == reference["state"].keys()
    for i, s in reference["state"].items():
        assert float(adam["state"][i]["step"]) == float(s["step"]), f"member {k} step"
        assert_close(adam["state"][i]["exp_avg"], s["exp_avg"], f"member {k} exp_avg {i}")
        assert_close(adam["state"][i]["exp_avg_sq"], s["exp_avg_sq"], f"member {k} exp_avg_sq {i}")


def reference_steps(net, optimiser, rows, variant) -> None:
    for start in range(0, rows["x"].shape[0], B):
        loss = reference_loss(net, {k: v[start : start + B] for k, v in rows.items()}, variant)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
