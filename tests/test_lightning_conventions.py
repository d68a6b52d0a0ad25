"""pgnn's LightningModule as a Lightning user drives it: ``build(cfg)``, a plain ``lightning.Trainer`` and
Lightning's own callbacks, checkpoints and resume (issue 23).

What is checked against what: the early stop against the rule as configured (min_delta larger than any
change: the first non-improving epoch), the test MSE against a recomputation from the checkpoint's
network with numpy, λ against its schedule's hand-computed values, ``global_step`` against the members'
own Adam step count, a resumed run against an uninterrupted one.
"""

from __future__ import annotations

import lightning.pytorch as L
import mujoco
import numpy as np
import pytest
import torch
from helpers.configs import TINY_ENV, TINY_TWO_PLANES, compose_train, make_cfg, run
from lightning.pytorch.callbacks import EarlyStopping, ModelCheckpoint

from pgnn import export
from pgnn.errors import CheckpointError, ConfigError
from pgnn.modules.baselines import physical_inputs
from pgnn.modules.checkpoint import read_checkpoint, write_checkpoint
from pgnn.modules.dynamics_module import DynamicsModule
from pgnn.modules.member_group import MemberGroup
from pgnn.sim import build_scene
from pgnn.training import build
from pgnn.training.build import build_module

STEPS_PER_EPOCH = -(-700 // 16)  # the tiny data: 7 training trajectories of 100 samples, batches of 16


def _cfg(data_dir, *overrides):
    # composed as a user's script would (hydra.compose), no Hydra run: trainer.compile=false keeps the tests quick
    return compose_train(f"paths.data_dir={data_dir}", *TINY_ENV, "trainer.compile=false", *overrides)


def _trainer(tmp_path, **kwargs) -> L.Trainer:
    kwargs = {"max_epochs": 4, "default_root_dir": tmp_path, "enable_progress_bar": False, **kwargs}
    return L.Trainer(accelerator="cpu", deterministic=True, enable_model_summary=False, **kwargs)


def _weights_and_adam(module: MemberGroup) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in module.state_dict().items()}


def test_a_plain_trainer_with_lightnings_callbacks_fits_stops_checkpoints_and_tests(tmp_path, data_dir):
    module, datamodule = build(_cfg(data_dir, "model=pgnn"))
    # min_delta far above any change: epoch 0 improves on nothing, epoch 1 cannot improve: stop after it
    stopping = EarlyStopping(monitor="val/mse", patience=1, min_delta=1e6)
    best = ModelCheckpoint(monitor="val/mse", dirpath=tmp_path / "ckpt", save_last=True)
    trainer = _trainer(tmp_path, max_epochs=10, callbacks=[stopping, best])
    trainer.fit(module, datamodule=datamodule)
    assert stopping.stopped_epoch == 1 and trainer.current_epoch == 2
    assert {"train/loss", "train/mse", "train/l_imp", "train/lambda", "val/mse"} <= set(trainer.callback_metrics)
    assert best.best_model_path.endswith(".ckpt") and (tmp_path / "ckpt" / "last.ckpt").is_file()
    assert trainer.global_step == 2 * STEPS_PER_EPOCH

    (scores,) = trainer.test(module, datamodule=datamodule, ckpt_path="best", verbose=False)
    model = DynamicsModule.load(best.best_model_path)
    test = datamodule.parts["test"]
    pred = model(test["x"]).detach().numpy().astype(np.float64)  # standardised, as the paper's metric
    sq = ((pred - test["y"].numpy()) ** 2).mean(axis=1)
    traj = test["traj"].numpy()
    expected = np.mean([sq[traj == t].mean() for t in np.unique(traj)])  # mean over trajectories of their means
    assert scores["test/mse"] == pytest.approx(expected, rel=1e-5)

    again = MemberGroup.load_from_checkpoint(best.best_model_path)
    for key, value in read_checkpoint(best.best_model_path)["state_dict"].items():
        assert torch.equal(again.state_dict()[key], value), key
    out = export.export(best.best_model_path, fmt="torchscript", out=tmp_path / "model.torchscript.pt")
    scripted = torch.jit.load(str(out))
    norm = datamodule.normaliser
    physical = test["x"][:5] * norm.x_std + norm.x_mean  # (q, qd, tau, u, phi) in physical units
    q, qd, tau, u, phi = physical[:, :7], physical[:, 7:14], physical[:, 14:21], physical[:, 21:24], physical[:, 24]
    exported = scripted(*(t.double() for t in (q, qd, tau, u, phi)))  # an export takes and returns float64
    torch.testing.assert_close(exported, model.predict(q, qd, tau, u, phi).double(), rtol=1e-5, atol=1e-4)


def test_resuming_a_plain_trainers_checkpoint_continues_epochs_and_adam(tmp_path, data_dir):
    cfg = _cfg(data_dir, "model=pgnn", "lambda_schedule=warm")  # warm: λ changes every epoch
    whole, datamodule = build(cfg)
    _trainer(tmp_path / "whole", max_epochs=3).fit(whole, datamodule=datamodule)

    part, datamodule = build(cfg)
    last = ModelCheckpoint(dirpath=tmp_path / "part", save_last=True)
    _trainer(tmp_path / "part", max_epochs=1, callbacks=[last]).fit(part, datamodule=datamodule)
    resumed, datamodule = build(cfg)
    trainer = _trainer(tmp_path / "resumed", max_epochs=3)
    trainer.fit(resumed, datamodule=datamodule, ckpt_path=str(tmp_path / "part" / "last.ckpt"))
    assert trainer.current_epoch == 3 and trainer.global_step == 3 * STEPS_PER_EPOCH
    expected = _weights_and_adam(whole)
    for key, value in _weights_and_adam(resumed).items():  # weights, Adam moments and step count, λ
        assert torch.equal(value, expected[key]), key
    assert float(resumed.adam_step[0]) == 3 * STEPS_PER_EPOCH


class _Lambdas(L.Callback):
    def __init__(self) -> None:
        self.seen: list[float] = []

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        self.seen.append(pl_module.lambdas()[0])


@pytest.mark.parametrize("schedule, expected", [("warm", [500.0, 450.0, 405.0]), ("cold", [0.0, 0.0, 0.0])])
def test_lambda_is_the_schedules_without_pgnns_callbacks(tmp_path, data_dir, schedule, expected):
    module, datamodule = build(_cfg(data_dir, "model=pgnn", f"lambda_schedule={schedule}"))
    seen = _Lambdas()
    _trainer(tmp_path, max_epochs=3, callbacks=[seen]).fit(module, datamodule=datamodule)
    # warm: max(50, 500 · 0.9^e); cold: 0 for its first 10 epochs (conf/lambda_schedule/cold.yaml)
    assert seen.seen == pytest.approx(expected)


def test_lambda_is_the_schedules_with_pgnns_callbacks(tmp_path, data_dir):
    results, objects = run(tmp_path / "run", data_dir, "model=pgnn", "lambda_schedule=warm", "trainer.max_epochs=3")
    assert results["epochs_run"] == 3
    assert objects["module"].lambdas()[0] == pytest.approx(405.0)  # 500 · 0.9², the last epoch's


@pytest.mark.parametrize("max_steps", [10, STEPS_PER_EPOCH + 6])  # within the first epoch, and into the second
def test_max_steps_stops_after_that_many_optimiser_steps(tmp_path, data_dir, max_steps):
    module, datamodule = build(_cfg(data_dir, "model=pgnn"))
    trainer = _trainer(tmp_path, max_epochs=100, max_steps=max_steps)
    trainer.fit(module, datamodule=datamodule)
    assert trainer.global_step == max_steps
    assert float(module.adam_step[0]) == max_steps  # the member's own Adam step count


def test_a_group_of_several_logs_one_key_per_member(tmp_path, data_dir):
    cfgs = [make_cfg(tmp_path / f"m{i}", data_dir, f"seed={i}", "trainer.compile=false") for i in range(2)]
    _, datamodule = build(cfgs[0])
    module = build_module(cfgs, datamodule)
    trainer = _trainer(tmp_path, max_epochs=1)
    trainer.fit(module, datamodule=datamodule)
    assert {"member0/val/mse", "member1/val/mse", "member1/train/loss"} <= set(trainer.callback_metrics)
    assert "val/mse" not in trainer.callback_metrics
    (scores,) = trainer.test(module, datamodule=datamodule, verbose=False)
    assert scores["member0/test/mse"] != scores["member1/test/mse"]
    trainer.save_checkpoint(tmp_path / "group.ckpt")
    with pytest.raises(CheckpointError, match="holds 2 members"):
        DynamicsModule.load(tmp_path / "group.ckpt")
    second = DynamicsModule.load(tmp_path / "group.ckpt", member=1)
    assert torch.equal(second.net.layers[0].bias, module.net.bias0[1, 0])


def test_pgnns_own_checkpoint_is_read_and_resumed_by_a_plain_trainer(tmp_path, data_dir):
    results, _ = run(tmp_path / "run", data_dir, "model=pgnn", "trainer.compile=false", "trainer.max_epochs=2")
    last = tmp_path / "run" / "checkpoints" / "last.ckpt"
    module = MemberGroup.load_from_checkpoint(last)
    assert module.k == 1 and float(module.adam_step[0]) == 2 * STEPS_PER_EPOCH
    _, datamodule = build(_cfg(data_dir, "model=pgnn"))
    trainer = _trainer(tmp_path / "plain", max_epochs=3)
    trainer.fit(module, datamodule=datamodule, ckpt_path=str(last))
    assert trainer.current_epoch == 3 and float(module.adam_step[0]) == 3 * STEPS_PER_EPOCH
    assert DynamicsModule.load(results["checkpoint"]).hparams["dataset_hashes"] == results["dataset_hashes"]


def test_pgnn_resumes_a_plain_trainers_checkpoint_as_its_own(tmp_path, data_dir):
    overrides = ("model=pgnn", "trainer.compile=false", "lambda_schedule=warm")
    whole, _ = run(tmp_path / "whole", data_dir, *overrides, "trainer.max_epochs=2")
    module, datamodule = build(_cfg(data_dir, *overrides[:1], "lambda_schedule=warm"))
    last = ModelCheckpoint(dirpath=tmp_path / "plain", save_last=True)
    _trainer(tmp_path / "plain", max_epochs=1, callbacks=[last]).fit(module, datamodule=datamodule)
    resumed, _ = run(
        tmp_path / "resumed", data_dir, *overrides, "trainer.max_epochs=2", f"resume={tmp_path / 'plain' / 'last.ckpt'}"
    )
    assert resumed["epochs_run"] == 2 and resumed["resumed_from"].endswith("last.ckpt")
    assert resumed["test"]["mse"] == whole["test"]["mse"]  # one epoch by a plain Trainer, one by pgnn: the same run


def test_an_earlier_pgnns_checkpoint_is_refused_with_one_clear_error(tmp_path):
    old = {"state_dict": {}, "hyper_parameters": {"net_cfg": {"_target_": "pgnn.modules.networks.MLP"}}}
    write_checkpoint(old, tmp_path / "old.ckpt")
    with pytest.raises(CheckpointError, match="earlier pgnn"):
        DynamicsModule.load(tmp_path / "old.ckpt")


def test_build_refuses_a_baseline_model(data_dir):
    with pytest.raises(ConfigError, match="baseline"):
        build(_cfg(data_dir, "model=constant"))


def test_a_plain_trainers_test_logs_the_tips_acceleration_error_where_the_tip_is_free(tmp_path, data_dir):
    # trained on the flat plane, tested on the 45° one, where most test samples are free (J_c recorded as zero)
    cfg = compose_train(
        f"paths.data_dir={data_dir}", "scenario=flat_to_incline", *TINY_TWO_PLANES, "trainer.compile=false"
    )
    module, datamodule = build(cfg)
    trainer = _trainer(tmp_path, max_epochs=1)
    trainer.fit(module, datamodule=datamodule)
    (scores,) = trainer.test(module, datamodule=datamodule, verbose=False)
    test = datamodule.parts["test"]
    free = test["phi"].numpy() < 0.5
    assert 0 < free.sum() < free.size
    norm = datamodule.normaliser
    with torch.no_grad():
        qdd_pred = (module(test["x"])[0] * norm.y_std + norm.y_mean).double().numpy()
    qdd_true = (test["y"] * norm.y_std + norm.y_mean).double().numpy()
    # where free, the tip site's Jacobian from MuJoCo; in contact, the recorded contact Jacobian (the metric's
    # definition: at MuJoCo's contact point, which is not exactly the tip site)
    scene = build_scene(datamodule.envs["incline_horizontal"])
    q = physical_inputs(datamodule, part="test")["q"]
    data = mujoco.MjData(scene.model)
    jacobian = np.zeros((len(q), 3, scene.model.nv))
    for b in np.flatnonzero(free):
        data.qpos[:] = q[b]
        mujoco.mj_forward(scene.model, data)
        mujoco.mj_jacSite(scene.model, data, jacobian[b], None, scene.tip_site)
    jacobian[~free] = test["jc"][~free].double().numpy()
    error = np.einsum("bij,bj->bi", jacobian, qdd_pred - qdd_true)
    expected = np.sqrt((error**2).sum(1).mean())
    assert np.isfinite(scores["test/tip_acc_rms"])
    assert scores["test/tip_acc_rms"] == pytest.approx(expected, rel=1e-4)
