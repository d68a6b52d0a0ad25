"""K stacked members train as K independent networks with ``torch.optim.Adam`` would, compiled or not.

The reference is written here independently of pgnn's loss code: each member an ``MLP`` of
``nn.Linear`` layers, its loss spelled out with ``einsum`` (MSE + λ · hinge or squared hinge on
in-contact samples, first or second order), ``loss.backward()`` and ``torch.optim.Adam``.

Tolerances (float32): the stacked step computes the same arithmetic, but ``baddbmm`` and inductor
order the reductions (the means, the gradients' sums over the batch) differently from ATen's
``addmm`` and autograd, so a step differs by float32 rounding (~1e-7 relative). Measured after 60
steps (five variants in one group): parameters differ by at most ~3e-8 (one ulp of the largest
weight), Adam's moments by ~4e-7 of their largest entry. The tolerance, 1e-5 relative plus 1e-5 of
the tensor's largest entry, leaves a factor ~25-300 for other CPUs' vector widths and still fails a
wrong update rule: a missing bias correction or a wrong β moves the parameters by ~lr = 1e-3 in
one step, a member mixed with another by far more.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys

import pytest
import torch
from helpers.configs import TINY_ENV, make_cfg, run
from helpers.paths import REPO
from helpers.processes import HANG_GUARD_S

from pgnn import training
from pgnn.data.datamodule import TensorBatches
from pgnn.errors import ConfigError, NonFiniteLossError
from pgnn.modules import losses
from pgnn.modules.checkpoint import read_checkpoint
from pgnn.modules.dynamics_module import DynamicsModule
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


def _rows(n: int, seed: int) -> dict[str, torch.Tensor]:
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


def _reference_loss(net: MLP, batch: dict, variant: tuple) -> torch.Tensor:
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


def _group(variants, *, compile_step: bool) -> tuple[MemberGroup, list[MLP]]:
    nets = []
    for seed in range(len(variants)):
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
        )
        for seed, v in enumerate(variants)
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


def _assert_close(actual, expected, what=""):
    atol = 1e-5 * float(expected.detach().abs().max()) if expected.numel() else 0.0
    torch.testing.assert_close(actual, expected, rtol=1e-5, atol=atol, msg=lambda m: f"{what}: {m}")


def _as_torch_adam(group: MemberGroup, k: int) -> tuple[dict[str, torch.Tensor], dict]:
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


def _assert_member_is(group: MemberGroup, k: int, net: MLP, optimiser: torch.optim.Adam) -> None:
    state, adam = _as_torch_adam(group, k)
    for name, p in net.state_dict().items():
        _assert_close(state[f"net.{name}"], p, f"member {k} {name}")
    reference = optimiser.state_dict()
    assert adam["param_groups"][0]["lr"] == reference["param_groups"][0]["lr"]
    assert adam["state"].keys() == reference["state"].keys()
    for i, s in reference["state"].items():
        assert float(adam["state"][i]["step"]) == float(s["step"]), f"member {k} step"
        _assert_close(adam["state"][i]["exp_avg"], s["exp_avg"], f"member {k} exp_avg {i}")
        _assert_close(adam["state"][i]["exp_avg_sq"], s["exp_avg_sq"], f"member {k} exp_avg_sq {i}")


@pytest.mark.parametrize("compile_step", [pytest.param(True, marks=needs_compiler), False], ids=["compiled", "eager"])
def test_each_member_trains_as_its_own_network_with_torch_adam(compile_step):
    group, nets = _group(VARIANTS, compile_step=compile_step)
    optimisers = [torch.optim.Adam(net.parameters(), lr=1e-3) for net in nets]
    rows = STEPS * B + 5  # and a short last minibatch, as an epoch ends
    data = [_rows(rows, seed=100 + k) for k in range(len(VARIANTS))]  # each member its own rows
    block = {key: torch.stack([d[key] for d in data]) for key in data[0]}
    group.on_train_epoch_start()
    group.training_step(block, 0)
    metrics, bad = group.epoch_train_metrics()
    assert bad == [None] * len(VARIANTS)
    if compile_step:
        assert group.step.kind == "compiled" and group.step.compile_seconds > 0
    for k, (net, optimiser, variant) in enumerate(zip(nets, optimisers, VARIANTS, strict=True)):
        total = 0.0
        for start in range(0, rows, B):
            batch = {key: v[start : start + B] for key, v in data[k].items()}
            loss = _reference_loss(net, batch, variant)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            total += float(loss.detach()) * batch["x"].shape[0]
        _assert_member_is(group, k, net, optimiser)
        assert metrics[k]["train/loss"] == pytest.approx(total / rows, rel=1e-5)


def _reference_steps(net, optimiser, rows, variant) -> None:
    for start in range(0, rows["x"].shape[0], B):
        loss = _reference_loss(net, {k: v[start : start + B] for k, v in rows.items()}, variant)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()


@needs_compiler
def test_stopped_members_no_longer_change_and_lambda_changes_need_no_recompilation():
    group, nets = _group(VARIANTS, compile_step=True)
    optimisers = [torch.optim.Adam(net.parameters(), lr=1e-3) for net in nets]
    data = [_rows(4 * B, seed=7 + k) for k in range(len(VARIANTS))]
    block = {key: torch.stack([d[key] for d in data]) for key in data[0]}
    group.on_train_epoch_start()
    group.training_step(block, 0)
    for net, optimiser, rows, variant in zip(nets, optimisers, data, VARIANTS, strict=True):
        _reference_steps(net, optimiser, rows, variant)
    # λ is set by this test below (as the schedules set it), so it is not among what must stay
    frozen = {k: v.clone() for k, v in group.state_dict().items() if not k.startswith(("normaliser", "lambda_imp"))}
    stopped = [1, 3, 4]
    group.stop_members(stopped)
    group.on_train_epoch_start()  # the next epoch steps the 2 active members only (a graph of 2)
    assert group._compact.tolist() == [0, 2]
    lambdas = ([70.0, 0.0, 30.0, 1.0, 1.0], [90.0, 0.0, 10.0, 1.0, 1.0])
    for n, values in enumerate(lambdas):
        group.set_lambdas(values)
        if n == 0:
            group.training_step(block, 1)
            first = group.step.compile_seconds
        else:
            with torch.compiler.set_stance("fail_on_recompile"):  # a new λ must not trace again
                group.training_step(block, 2)
        for k in (0, 2):
            _reference_steps(nets[k], optimisers[k], data[k], (*VARIANTS[k][:3], values[k]))
    assert group.step.compile_seconds == first
    for k in (0, 2):
        _assert_member_is(group, k, nets[k], optimisers[k])
    for key, before in frozen.items():  # parameters, Adam moments, step count of the stopped: exactly kept
        for k in stopped:
            assert torch.equal(group.state_dict()[key][k], before[k]), (key, k)
        if key.startswith(("net.", "exp_avg", "adam_step")):  # the active member's weights and Adam moved
            assert not torch.equal(group.state_dict()[key][0], before[0]), key


def test_member_batches_are_the_single_runs_batches():
    t = {"a": torch.arange(50), "b": torch.arange(50) * 2}
    group = list(TensorBatches(t, batch_size=16, member_seeds=[3, 5], epoch_fn=lambda: 2))
    alone = list(TensorBatches(t, batch_size=16, member_seeds=[5], epoch_fn=lambda: 2))
    assert [b["a"].shape for b in group] == [(2, 16)] * 3 + [(2, 2)]
    for g, a in zip(group, alone, strict=True):
        assert torch.equal(g["a"][1], a["a"][0]) and torch.equal(g["b"], 2 * g["a"])
    # the order is torch.randperm under the documented seed (seed * 1_000_003 + epoch)
    expected = torch.randperm(50, generator=torch.Generator().manual_seed(3 * 1_000_003 + 2))
    assert torch.equal(torch.cat([b["a"][0] for b in group]), expected)


# ---- real runs through pgnn.train ---------------------------------------------------------------

METRICS = ("mse", "nmse", "mse_phys", "mse_pooled", "mse_contact", "violation_rate", "violation_mean")
MEMBERS = [("seed=0", "model=pgnn"), ("seed=1", "model=pgnn", "lambda_schedule=warm"), ("seed=0", "model=ffnn")]


def _assert_same_results(a: dict, b: dict, rel: float) -> None:
    for key in METRICS:
        assert a["test"][key] == pytest.approx(b["test"][key], rel=rel, abs=1e-7), key
    assert a["best_val_mse"] == pytest.approx(b["best_val_mse"], rel=rel)
    assert (a["epochs_run"], a["best_epoch"], a["n_samples"]) == (b["epochs_run"], b["best_epoch"], b["n_samples"])


def test_members_start_from_their_single_runs_weights(tmp_path, data_dir):
    # lr = 0: the weights never move, so each member's best checkpoint holds its initial weights
    cfgs = [
        make_cfg(tmp_path / f"m{i}", data_dir, *m, "trainer.max_epochs=1", "model.optimizer.lr=0")
        for i, m in enumerate(MEMBERS)
    ]
    results = training.train_group(cfgs)
    for (seed, *_), res in zip(MEMBERS, results, strict=True):
        torch.manual_seed(int(seed.split("=")[1]))  # what the single run's seeding gives MLP()
        expected = MLP().state_dict()
        state = DynamicsModule.load(res["checkpoint"]).net.state_dict()
        for name, value in expected.items():
            assert torch.equal(state[name], value), name
        assert res["group"]["members"] == 3


def test_members_of_a_group_end_as_their_runs_alone(tmp_path, data_dir):
    """After 2 epochs (88 steps) a member's metrics equal its single run's to 1e-6 relative.

    Both run the same stacked step (K = 3 against K = 1); measured here they agree exactly, as
    ``baddbmm`` computes each member's product alone. 1e-6 allows another BLAS to order a sum
    differently (float32 rounding, amplified by Adam over 88 steps, stays below ~1e-6); a member
    seeing another's batches or weights differs in the first digit.
    """
    cfgs = [make_cfg(tmp_path / f"member{i}", data_dir, *m) for i, m in enumerate(MEMBERS)]
    together = training.train_group(cfgs)
    for i, m in enumerate(MEMBERS):
        alone, _ = run(tmp_path / f"alone{i}", data_dir, *m)
        assert together[i]["group"]["members"] == 3 and alone["group"]["members"] == 1
        _assert_same_results(together[i], alone, rel=1e-6)
    assert together[0]["test"]["mse"] != together[1]["test"]["mse"] != together[2]["test"]["mse"]


def test_a_failing_member_fails_alone(tmp_path, data_dir, monkeypatch):
    # L_IMP made NaN: the PGNN member's loss is not finite from its first step; the FFNN member never computes it
    monkeypatch.setattr(losses, "contact_penalty", lambda s, *, phi, penalty: (s * float("nan")).sum(-1))
    cfgs = [make_cfg(tmp_path / "ffnn", data_dir, "model=ffnn"), make_cfg(tmp_path / "pgnn", data_dir, "model=pgnn")]
    ok, bad = training.train_group(cfgs)
    assert isinstance(bad, NonFiniteLossError) and "epoch 0, step 0" in str(bad)
    assert not (tmp_path / "pgnn" / "results.json").exists()
    monkeypatch.undo()
    alone, _ = run(tmp_path / "alone", data_dir, "model=ffnn")
    _assert_same_results(ok, alone, rel=1e-6)


@needs_compiler
@pytest.mark.parametrize("model", ["pgnn", "ffnn"])
def test_compiled_run_matches_uncompiled_run_and_their_checkpoints_resume_each_other(tmp_path, data_dir, model):
    common = [f"model={model}", "seed=0", "lambda_schedule=warm"]  # warm: λ changes every epoch
    eager, _ = run(tmp_path / "eager", data_dir, *common, "trainer.compile=false")
    compiled, _ = run(tmp_path / "compiled", data_dir, *common, "trainer.compile=true")
    assert eager["training_step"] == {"kind": "eager", "fallback_reason": None, "compile_s": None}
    assert compiled["training_step"]["kind"] == "compiled" and compiled["training_step"]["compile_s"] >= 0
    _assert_same_results(compiled, eager, rel=1e-5)
    a, b = read_checkpoint(compiled["checkpoint"]), read_checkpoint(eager["checkpoint"])
    assert (a["epoch"], a["global_step"]) == (b["epoch"], b["global_step"]) == (1, 2 * -(-700 // 16))
    for key in a["state_dict"]:
        _assert_close(a["state_dict"][key], b["state_dict"][key], key)
    for first, then in (("true", "false"), ("false", "true")):
        part = tmp_path / f"part-{first}"
        run(part, data_dir, *common, "trainer.max_epochs=1", f"trainer.compile={first}")
        resumed, _ = run(
            tmp_path / f"resumed-{then}",
            data_dir,
            *common,
            f"trainer.compile={then}",
            f"resume={part / 'checkpoints' / 'last.ckpt'}",
        )
        assert resumed["epochs_run"] == 2
        assert resumed["training_step"]["kind"] == {"true": "compiled", "false": "eager"}[then]
        _assert_same_results(resumed, eager, rel=1e-5)


def test_without_a_cxx_compiler_the_run_falls_back_to_the_uncompiled_step_with_one_warning(tmp_path, data_dir):
    # Inductor reads the compiler from $CXX when it is imported; a fresh cache dir holds no compiled
    # kernels that would make the compiler unnecessary.
    env = {**os.environ, "CXX": "/nonexistent/g++", "TORCHINDUCTOR_CACHE_DIR": str(tmp_path / "inductor-cache")}
    out = tmp_path / "run"
    args = [f"paths.data_dir={data_dir}", f"hydra.run.dir={out}", "trainer.max_epochs=2", *TINY_ENV]
    proc = subprocess.run(
        [sys.executable, "-W", "always", "-m", "pgnn.train", *args],  # always: a repeated warning would show
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=HANG_GUARD_S,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stderr.count("CompileFallbackWarning") == 1, proc.stderr[-3000:]
    results = json.loads((out / "results.json").read_text())
    assert results["status"] == "ok" and results["training_step"]["kind"] == "eager"
    assert "InvalidCxxCompiler" in results["training_step"]["fallback_reason"]


@pytest.mark.parametrize(
    "override, named",
    [
        ("+model.optimizer.weight_decay=0.001", "model.optimizer.weight_decay = 0.001 is invalid"),
        ("+model.optimizer.amsgrad=true", "model.optimizer.amsgrad = True is invalid"),
        ("model.optimizer._target_=torch.optim.SGD", "torch.optim.Adam only"),
        ("trainer.compile=maybe", r"trainer\.compile = 'maybe' is invalid"),
    ],
)
def test_settings_the_step_does_not_implement_are_refused_before_training(tmp_path, override, named):
    with pytest.raises(ConfigError, match=named):
        run(tmp_path / "out", tmp_path / "no_data", override)
    assert not (tmp_path / "no_data").exists()


def _subnormal_count(tensors) -> int:
    return sum(int(((t.abs() > 0) & (t.abs() < torch.finfo(t.dtype).tiny)).sum()) for t in tensors)


def test_subnormal_adam_moments_are_flushed_without_changing_a_parameter(monkeypatch):
    def stepped(flush: bool) -> MemberGroup:
        group, _ = _group(VARIANTS[:2], compile_step=False)
        for name, _ in group.net.member_parameter_names():  # every fourth moment subnormal, as a dead unit's decay
            for moment in (getattr(group, f"exp_avg_{name}"), getattr(group, f"exp_avg_sq_{name}")):
                moment.view(-1)[::4] = 3e-40
        if not flush:
            monkeypatch.setattr("pgnn.modules.member_group.denormals_flushed", contextlib.nullcontext)
        data = [_rows(4 * B, seed=7 + k) for k in range(2)]
        group.on_train_epoch_start()
        group.training_step({key: torch.stack([d[key] for d in data]) for key in data[0]}, 0)
        return group

    flushed = stepped(True)
    kept = stepped(False)  # after: the monkeypatch lasts to the test's end
    moments = [f"exp_avg{s}_{name}" for name, _ in kept.net.member_parameter_names() for s in ("", "_sq")]
    assert _subnormal_count(getattr(kept, m) for m in moments) > 0  # kept: still subnormal after 4 steps
    assert _subnormal_count(getattr(flushed, m) for m in moments) == 0
    for name, value in kept.net.state_dict().items():
        assert torch.equal(flushed.net.state_dict()[name], value), name
    assert float(torch.tensor([1e-38]) / 100) > 0  # the thread's default (subnormals kept) is back
