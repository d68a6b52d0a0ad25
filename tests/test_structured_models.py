"""The physics-structured models (model=residual, model=contact_force): what their structure guarantees,
checked against MuJoCo's own dynamics and against the definitions, and that they train as members.

- the contact force: f_n ≥ 0 and |f_t| ≤ μ f_n for any network output, so the force never pulls the
  tip into the plane; its frictionless part accelerates the tip out of the plane (MuJoCo's M⁻¹);
- a residual model whose network outputs zero is the rigid-body prior, MuJoCo's contact-free q̈;
- a contact-force model in free motion (φ = 0) is the prior alone, whatever its weights;
- a structured member of a stacked group trains as it trains alone, and its checkpoint predicts
  what the group predicted.
"""

from __future__ import annotations

import copy

import lightning.pytorch as L
import mujoco
import numpy as np
import pytest
import torch
from helpers.configs import TINY_ENV, compose_train, make_cfg
from helpers.structured import zero_residual
from omegaconf import OmegaConf, open_dict

from pgnn import export, rollouts, training
from pgnn.errors import ConfigError
from pgnn.modules.baselines import physical_inputs, predict_baseline
from pgnn.modules.dynamics_module import DynamicsModule
from pgnn.modules.predictors import baseline_predict, network_predictor
from pgnn.modules.structure import contact_force, structured_qdd, tangent_basis
from pgnn.sim import build_scene, rigid_body_qdd
from pgnn.sim.evaluation import evaluate_model
from pgnn.training import build
from pgnn.training.build import build_module

ENV = "flat_horizontal"


def _cfg(data_dir, *overrides):
    return compose_train(f"paths.data_dir={data_dir}", *TINY_ENV, "trainer.compile=false", *overrides)


def _trainer(tmp_path, **kwargs) -> L.Trainer:
    kwargs = {"max_epochs": 1, "default_root_dir": tmp_path, "enable_progress_bar": False, **kwargs}
    return L.Trainer(accelerator="cpu", deterministic=True, enable_model_summary=False, logger=False, **kwargs)


def _normals(n: int, seed: int) -> torch.Tensor:
    u = torch.randn(n, 3, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    return u / u.norm(dim=1, keepdim=True)


def test_the_contact_force_only_pushes_and_stays_in_its_friction_cone():
    gen = torch.Generator().manual_seed(0)
    out = 10 * torch.randn(4000, 3, generator=gen, dtype=torch.float64)  # far outside a trained range too
    u = _normals(4000, 1)
    for mu_raw in (-3.0, 0.0, 2.0):
        force = contact_force(out, torch.tensor([[mu_raw]], dtype=torch.float64), u, torch.tensor(7.0))
        normal = (force * u).sum(1)
        tangential = (force - normal[:, None] * u).norm(dim=1)
        mu = np.log1p(np.exp(mu_raw))  # softplus, by hand
        assert bool((normal >= 0).all())
        assert bool((tangential <= mu * normal * (1 + 1e-12) + 1e-12).all())
    t1, t2 = tangent_basis(u)
    basis = torch.stack([t1, t2, u], dim=1)  # orthonormal rows
    torch.testing.assert_close(basis @ basis.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(4000, 3, 3))


def test_the_frictionless_contact_term_accelerates_the_tip_out_of_the_plane(data_dir):
    """uᵀ J_c M⁻¹ J_cᵀ u f_n ≥ 0 with MuJoCo's M at recorded contact states: the prior plus the contact term
    never moves the tip further into the plane than the prior alone."""
    _, datamodule = build(_cfg(data_dir, "model=contact_force"))
    test = datamodule.parts["test"]
    raw = physical_inputs(datamodule, part="test")
    scene = build_scene(datamodule.envs[ENV])
    data, mass = mujoco.MjData(scene.model), np.empty((7, 7))
    rows = np.flatnonzero(test["phi"].numpy() > 0.5)[:20]
    minv_jct = []
    for r in rows:
        data.qpos[:] = raw["q"][r]
        mujoco.mj_forward(scene.model, data)
        mujoco.mj_fullM(scene.model, data, mass)
        minv_jct.append(np.linalg.solve(mass, test["jc"][r].double().numpy().T))
    batch = {
        "prior_qdd": torch.zeros(len(rows), 7, dtype=torch.float64),
        "minv_jct": torch.from_numpy(np.stack(minv_jct)),
        "u": test["u"][rows].double(),
        "phi": torch.ones(len(rows), dtype=torch.float64),
    }
    out = torch.zeros(len(rows), 3, dtype=torch.float64)
    out[:, 0] = torch.linspace(-5, 5, len(rows), dtype=torch.float64)  # any normal output, no tangential one
    stats = {"force_scale": torch.tensor(3.0, dtype=torch.float64)}
    qdd = structured_qdd("contact_force", out, [torch.zeros(1, 1, dtype=torch.float64)], batch, stats)
    s = (batch["u"] * torch.einsum("bij,bj->bi", test["jc"][rows].double(), qdd)).sum(1)
    assert bool((s > 0).all())


@pytest.mark.parametrize("error", [0.0, 0.2])
def test_a_residual_model_with_a_zero_residual_is_its_prior(data_dir, error):
    module, datamodule = build(_cfg(data_dir, "model=residual", f"model.prior.error={error}"))
    zero_residual(module)
    network = DynamicsModule.from_group(module, 0)
    raw = physical_inputs(datamodule, part="test")
    test = datamodule.parts["test"]
    contact = {k: test[k].double().numpy() for k in ("jc", "minv_a", "jdot_qd")}
    scene = build_scene(datamodule.envs[ENV])
    qdd = network_predictor(network, scene)(**raw, u=test["u"].double().numpy(), phi=test["phi"].numpy(), **contact)
    if error == 0.0:  # MuJoCo's own contact-free dynamics
        np.testing.assert_allclose(qdd, rigid_body_qdd(scene, **raw), rtol=1e-4, atol=1e-4)
    else:  # a perturbed robot's: not MuJoCo's, by the prior's error
        assert not np.allclose(qdd, rigid_body_qdd(scene, **raw), rtol=1e-3, atol=1e-3)


def test_a_contact_force_model_in_free_motion_is_its_prior(data_dir):
    module, datamodule = build(_cfg(data_dir, "model=contact_force", "seed=3"))
    network = DynamicsModule.from_group(module, 0)  # untrained, random weights
    raw = physical_inputs(datamodule, part="test")
    test = datamodule.parts["test"]
    n = len(raw["q"])
    free = {"u": np.zeros((n, 3)), "phi": np.zeros(n), "jc": test["jc"].double().numpy()}
    scene = build_scene(datamodule.envs[ENV])
    qdd = network_predictor(network, scene)(**raw, **free, minv_a=np.zeros((n, 7)), jdot_qd=np.zeros((n, 3)))
    np.testing.assert_allclose(qdd, rigid_body_qdd(scene, **raw), rtol=1e-4, atol=1e-4)
    in_contact = {"u": test["u"].double().numpy(), "phi": test["phi"].numpy(), "jc": free["jc"]}
    pushed = network_predictor(network, scene)(**raw, **in_contact, minv_a=np.zeros((n, 7)), jdot_qd=np.zeros((n, 3)))
    assert not np.allclose(pushed, qdd)  # in contact, the same weights add a force


@pytest.mark.parametrize("model", ["residual", "contact_force"])
def test_a_structured_member_trains_in_a_group_as_alone_and_its_checkpoint_predicts_as_the_group(
    tmp_path, data_dir, model
):
    alone_cfg = _cfg(data_dir, f"model={model}", "seed=1", "model.use_penalty=true")
    alone, datamodule = build(alone_cfg)
    trainer = _trainer(tmp_path / "alone", max_steps=25, limit_val_batches=0)
    trainer.fit(alone, datamodule=datamodule)
    trainer.save_checkpoint(tmp_path / "alone.ckpt")
    cfgs = [_cfg(data_dir, f"model={model}", f"seed={s}", "model.use_penalty=true") for s in (0, 1)]
    group = build_module(cfgs, datamodule)
    _trainer(tmp_path / "group", max_steps=25, limit_val_batches=0).fit(group, datamodule=datamodule)
    for name, value in alone.net.named_parameters():
        torch.testing.assert_close(getattr(group.net, name)[1], value[0], rtol=1e-5, atol=1e-6)
    if model == "contact_force":
        assert float(alone.net.mu_raw.abs().max()) > 0  # μ is learned: it moved from its start, 0

    trainer.test(alone, datamodule=datamodule, verbose=False)
    network = DynamicsModule.load(str(tmp_path / "alone.ckpt"))
    test = datamodule.parts["test"]
    raw = physical_inputs(datamodule, part="test")
    contact = {k: test[k].double().numpy() for k in ("jc", "minv_a", "jdot_qd")}
    scene = build_scene(datamodule.envs[ENV])
    qdd = network_predictor(network, scene)(**raw, u=test["u"].double().numpy(), phi=test["phi"].numpy(), **contact)
    np.testing.assert_allclose(qdd, alone.test_outputs[0]["qdd_pred"].double().numpy(), rtol=1e-4, atol=1e-4)
    with pytest.raises(ConfigError, match="rigid-body prior"):  # the exported interface has no prior's terms
        export.export(tmp_path / "alone.ckpt", fmt="torchscript")


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("model.prior.error=1.5", "model.prior.error = 1.5 is invalid"),
        ("model.prior.error=-0.1", "model.prior.error = -0.1 is invalid"),
        ("model.structure=spring", "model.structure = 'spring' is invalid"),
    ],
)
def test_a_bad_structure_or_prior_is_refused_before_any_data(tmp_path, override, message):
    with pytest.raises(ConfigError, match=message.replace(".", r"\.")):
        build(_cfg(tmp_path / "no_data", "model=residual", override))
    assert not (tmp_path / "no_data").exists()


def test_a_wrong_prior_makes_rigid_body_wrong_by_its_error_and_zero_is_mujocos(data_dir):
    _, datamodule = build(_cfg(data_dir, "model=residual"))
    raw = physical_inputs(datamodule, part="test")
    scene = build_scene(datamodule.envs[ENV])
    exact = predict_baseline("rigid_body", datamodule, prior={"error": 0.0, "seed": 4}).numpy()
    assert np.array_equal(exact, rigid_body_qdd(scene, **raw))  # ε = 0: MuJoCo's model exactly, whatever the seed
    wrong = predict_baseline("rigid_body", datamodule, prior={"error": 0.3, "seed": 4}).numpy()
    relative = np.linalg.norm(wrong - exact) / np.linalg.norm(exact)
    assert 1e-3 < relative < 1.0


def test_a_residual_model_holds_the_inputs_its_flat_data_never_varied(data_dir):
    """On the flat plane φ = 1 and u = (0, 0, 1) on every training sample: a lift-off (φ = 0, u = 0) reaches the
    network as the training value, not through first-layer weights that never had a gradient."""
    module, datamodule = build(_cfg(data_dir, "model=residual", "seed=2"))
    network = DynamicsModule.from_group(module, 0)
    raw = physical_inputs(datamodule, part="test")
    test = datamodule.parts["test"]
    n = len(raw["q"])
    scene = build_scene(datamodule.envs[ENV])
    rest = {"jc": test["jc"].double().numpy(), "minv_a": np.zeros((n, 7)), "jdot_qd": np.zeros((n, 3))}
    predict = network_predictor(network, scene)
    in_contact = predict(**raw, u=test["u"].double().numpy(), phi=test["phi"].numpy(), **rest)
    lifted = predict(**raw, u=np.zeros((n, 3)), phi=np.zeros(n), **rest)
    assert bool((test["phi"] == 1).all())
    np.testing.assert_array_equal(lifted, in_contact)
    assert not np.allclose(in_contact, rigid_body_qdd(scene, **raw), atol=1e-3)  # the network does add a residual


def test_a_contact_force_model_without_force_rolls_out_as_rigid_body_and_the_command_rolls_it_out(tmp_path, data_dir):
    """In the closed loop a contact-force model whose force is zero (normal output far below softplus's knee)
    is its prior: it tracks as the rigid_body baseline (MuJoCo's contact-free dynamics) does, to float32."""
    cfg = make_cfg(tmp_path / "run", data_dir, "model=contact_force", "trainer.compile=false", "trainer.max_epochs=1")
    results, _ = training.train(cfg)
    task = copy.deepcopy(cfg)
    with open_dict(task):
        del task["hydra"]
    (tmp_path / "run" / ".hydra").mkdir(parents=True, exist_ok=True)
    OmegaConf.save(task, tmp_path / "run" / ".hydra" / "config.yaml")
    written = rollouts.evaluate_run(tmp_path / "run", trajectories=1)
    assert written["model"] == "contact_force" and written["n_trajectories"] == 1

    network = DynamicsModule.load(results["checkpoint"])
    last = network.net.layers[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor([-60.0, 0.0, 0.0]))  # f_n = F softplus(-60) ~ 1e-26 F: no force
    datamodule = training.build_datamodule(cfg)
    datamodule.setup("fit")
    scene = build_scene(datamodule.envs[ENV])
    first = [int(datamodule.splits[ENV].test[0])]
    common = {"env_cfg": datamodule.envs[ENV], "arrays": datamodule.datasets[ENV].arrays, "trajectories": first}
    without_force = evaluate_model(predict=network_predictor(network, scene), **common)
    rigid = evaluate_model(predict=baseline_predict("rigid_body", datamodule, env=ENV), **common)
    a, b = without_force["trajectories"][0], rigid["trajectories"][0]
    assert not a["diverged"] and not b["diverged"]
    assert a["tracking_rms_mm"] == pytest.approx(b["tracking_rms_mm"], rel=1e-3, abs=1e-3)
