"""Adaptive λ: learning-rate annealing and ReLoBRaLo, their update rules against hand-computed cases."""

from __future__ import annotations

import math

import pytest
import torch
from helpers.configs import make_cfg as train_cfg

from pgnn import training
from pgnn.modules.checkpoint import read_checkpoint
from pgnn.modules.gradient_probe import gradient_probe
from pgnn.modules.lambda_rules import Annealing, ReLoBRaLo
from pgnn.modules.member_step import Variants


def test_annealing_on_a_two_parameter_network_by_hand():
    """One linear layer, input 0: the prediction is the bias b = (-1, 3) against y = (1, 1).

    ∇_b MSE = 2 (b - y) / (B n) = (-2, 2); the weight's gradient is 0 (input 0). J_c picks q̈_0 and
    u = +z, so s = b_0 = -1 violates: ∇_b L_IMP = (-1, 0). Over the 4 parameters: max|∇MSE| = 2,
    mean|∇L_IMP| = 1/4, so λ̂ = 8 and λ = 0.9 · 50 + 0.1 · 8 = 45.8; cos = 2 / (√8 · 1).
    """
    params = [torch.zeros(1, 1, 2), torch.tensor([[[-1.0, 3.0]]])]
    jc = torch.zeros(1, 1, 3, 2)
    jc[0, 0, 2, 0] = 1.0
    batch = {
        "x": torch.zeros(1, 1, 1),
        "y": torch.tensor([[[1.0, 1.0]]]),
        "u": torch.tensor([[[0.0, 0.0, 1.0]]]),
        "jc": jc,
        "phi": torch.ones(1, 1),
        "jdot_qd": torch.zeros(1, 1, 3),
    }
    members = {
        "lambda_imp": torch.tensor([50.0]),
        "use_penalty": torch.tensor([True]),
        "squared_hinge": torch.tensor([False]),
        "second_order": torch.tensor([False]),
    }
    variants = Variants(penalty=True, squared_hinge=False, second_order=False)
    stats = gradient_probe(params, batch, members, torch.zeros(2), torch.ones(2), variants)
    assert float(stats["grad_max_mse"][0]) == pytest.approx(2.0)
    assert float(stats["grad_mean_imp"][0]) == pytest.approx(0.25)
    assert float(stats["cosine"][0]) == pytest.approx(2 / math.sqrt(8))
    lam = Annealing.update(
        torch.tensor([50.0, 50.0]),
        grad_max_mse=torch.tensor([2.0, 2.0]),
        grad_mean_imp=torch.tensor([0.25, 0.0]),  # the second: L_IMP inactive, no update
        alpha=0.1,
    )
    assert lam.tolist() == [pytest.approx(45.8), 50.0]


def test_relobralo_update_by_hand():
    """w = (1, 1), L(t) = (2, 1), L(t-1) = (1, 1), L(0) = (4, 2), T = 1, α = 0.5, ρ = 1:
    bal(t, 0) = 2 softmax(0.5, 0.5) = (1, 1); bal(t, t-1) = 2 softmax(2, 1) = (2e/(e+1), 2/(e+1));
    w = 0.5 (1, 1) + 0.5 bal(t, t-1) = (1.2310586, 0.7689414). With ρ = 0 the history is bal(t, 0) = (1, 1)."""
    e = math.e
    args = dict(
        losses=torch.tensor([[2.0, 1.0]]),
        last=torch.tensor([[1.0, 1.0]]),
        first=torch.tensor([[4.0, 2.0]]),
        alpha=0.5,
        temperature=1.0,
    )
    w = ReLoBRaLo.update(torch.tensor([[1.0, 1.0]]), rho=torch.tensor([1.0]), **args)
    expected = [0.5 + e / (e + 1), 0.5 + 1 / (e + 1)]
    assert w[0].tolist() == pytest.approx(expected)
    w = ReLoBRaLo.update(torch.tensor([[3.0, 0.5]]), rho=torch.tensor([0.0]), **args)  # lookback to L(0)
    assert w[0].tolist() == pytest.approx(expected)


# On the 45° plane (half the samples in contact) early predictions violate the constraint on many
# minibatches; on the flat plane L_IMP is inactive on nearly every minibatch, and so are the updates.
INCLINE = ["scenario=incline"] + [f"scenario.envs.incline_horizontal.{k}" for k in ("n_trajectories=10", "period_s=1")]
ADAPTIVE = [
    ("lambda_schedule=annealing", "lambda_schedule.update_every=5"),
    ("lambda_schedule=relobralo",),
]


def make_cfg(out, data_dir, *overrides):
    """A tiny 45° plane run (10 one-second trajectories), 2 epochs unless overridden."""
    return train_cfg(out, data_dir, *overrides, tiny=tuple(INCLINE))


def run(out, data_dir, *overrides):
    return training.train(make_cfg(out, data_dir, *overrides))


@pytest.mark.parametrize("schedule", ADAPTIVE, ids=["annealing", "relobralo"])
def test_an_adaptive_member_trains_as_alone_resumes_and_logs_lambda(tmp_path, data_dir, schedule):
    cfgs = [
        make_cfg(tmp_path / "adaptive", data_dir, *schedule, "trainer.max_epochs=3"),
        make_cfg(tmp_path / "constant", data_dir, "seed=1", "trainer.max_epochs=3"),
    ]
    together, constant = training.train_group(cfgs)
    alone, objects = run(tmp_path / "alone", data_dir, *schedule, "trainer.max_epochs=3")
    assert together["test"]["mse"] == pytest.approx(alone["test"]["mse"], rel=1e-6)
    lam = objects["module"].lambdas()[0]
    assert lam != 50.0 and math.isfinite(lam)  # it moved from its start
    assert constant["lambda_schedule"]["name"] == "constant"
    # killed after epoch 1 and resumed from last.ckpt: the adaptive state travels in the checkpoint
    run(tmp_path / "part", data_dir, *schedule, "trainer.max_epochs=1")
    last = tmp_path / "part" / "checkpoints" / "last.ckpt"
    assert set(read_checkpoint(last)["state_dict"]) >= {"lambda_imp", "relobralo_weights"}
    resumed, objects = run(tmp_path / "resumed", data_dir, *schedule, "trainer.max_epochs=3", f"resume={last}")
    assert resumed["test"]["mse"] == pytest.approx(alone["test"]["mse"], rel=1e-6)
    assert objects["module"].lambdas()[0] == pytest.approx(lam, rel=1e-6)


def test_the_gradient_cosine_and_lambda_reach_tensorboard(tmp_path, data_dir):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run(tmp_path, data_dir, "lambda_schedule=annealing", "lambda_schedule.update_every=5", "trainer.max_epochs=3")
    values = {}
    for event_file in (tmp_path / "tensorboard").glob("events.out.tfevents.*"):
        acc = EventAccumulator(str(event_file))
        acc.Reload()
        for tag in ("train/lambda", "train/grad_cosine"):
            if tag in acc.Tags()["scalars"]:
                values[tag] = [e.value for e in acc.Scalars(tag)]
    assert len(values["train/lambda"]) == 3 and values["train/lambda"][-1] != 50.0  # logged every epoch
    assert all(-1.0 <= c <= 1.0 for c in values["train/grad_cosine"])
