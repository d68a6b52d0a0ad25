"""The wall (model.prior.wall_hz, model=residual_wall): the plane as rigid below the training data's deepest
penetration, checked against hand-worked cases, the recorded data and MuJoCo's closed loop.

- below the floor an in-contact prediction is lifted, along M⁻¹J_cᵀu only, to the normal acceleration of
  a critically damped spring-damper, and never lowered; above the floor, or free, it is left as it is;
- the floor is the deepest in-contact tip distance of the training trajectories (read from the dataset);
- a run with the wall trains exactly as one without it (the same weights from the same seed);
- a structured model's mass-metric projection moves along its prior's M⁻¹J_cᵀu (its own mass matrix);
- in MuJoCo's closed loop the rigid-body prior alone sinks millimetres into the plane; with the wall the
  same model stays within a few hundredths of a millimetre of the floor, and tracks as it did.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
import torch
from helpers.configs import TINY_ENV, compose_train, make_cfg, run
from helpers.structured import zero_residual

from pgnn.errors import ConfigError
from pgnn.modules.baselines import physical_inputs
from pgnn.modules.dynamics_module import DynamicsModule
from pgnn.modules.member_group import MemberGroup
from pgnn.modules.normaliser import Normaliser
from pgnn.modules.predictors import network_predictor, tip_distances
from pgnn.modules.wall import wall_qdd
from pgnn.sim import build_scene
from pgnn.sim.evaluation import evaluate_model
from pgnn.sim.prior import rigid_body_prior
from pgnn.training import build, train_group
from pgnn.training.build import build_module
from pgnn.training.checks import check_config
from pgnn.training.identity import member_group_key

ENV = "flat_horizontal"


def _cfg(data_dir, *overrides):
    return compose_train(f"paths.data_dir={data_dir}", *TINY_ENV, "trainer.compile=false", *overrides)


def test_the_wall_lifts_a_row_below_the_floor_to_the_spring_damper_and_leaves_the_others():
    """Two joints, the tip moving with joint 2 along the normal y: s = q̈₂ + (J̇q̇)_y; M = diag(2, 4), so
    M⁻¹J_cᵀu = (0, 1/4) and the lift moves q̈₂ alone."""
    f64 = torch.float64
    rows = 5
    jc = torch.tensor([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]], dtype=f64).expand(rows, 3, 2)
    u = torch.tensor([0.0, 1.0, 0.0], dtype=f64).expand(rows, 3)
    direction = torch.tensor([0.0, 0.25], dtype=f64).expand(rows, 2)
    jdot_qd = torch.tensor([0.0, 0.5, 0.0], dtype=f64).expand(rows, 3)
    floor = torch.tensor(-1e-4, dtype=f64)
    # rows: sinking and deep; deep but already pushed out hard; above the floor; free; deep, moving out
    tip_dist = torch.tensor([-3e-4, -3e-4, -0.5e-4, -3e-4, -3e-4], dtype=f64)
    tip_vn = torch.tensor([-0.01, -0.01, -0.01, -0.01, 0.2], dtype=f64)
    phi = torch.tensor([1.0, 1.0, 1.0, 0.0, 1.0], dtype=f64)
    qdd = torch.tensor([[3.0, -1.0], [3.0, 50.0], [3.0, -1.0], [3.0, -1.0], [3.0, -1.0]], dtype=f64)
    out = wall_qdd(
        qdd, tip_dist=tip_dist, tip_vn=tip_vn, u=u, jc=jc, phi=phi, jdot_qd=jdot_qd,
        direction=direction, floor=floor, wall_hz=10.0,
    )  # fmt: skip
    omega = 2 * math.pi * 10.0
    target0 = omega**2 * 2e-4 + 2 * omega * 0.01  # ω²(floor − d) − 2ω v_n, by hand: 2.0462 m/s²
    assert out[0, 1].item() + 0.5 == pytest.approx(target0, rel=1e-12)
    target4 = omega**2 * 2e-4 - 2 * omega * 0.2  # -24.343: moving out fast enough, s = -0.5 already above it
    assert target4 < -1.0 + 0.5
    np.testing.assert_array_equal(out[:, 0].numpy(), qdd[:, 0].numpy())  # only along M⁻¹J_cᵀu
    np.testing.assert_array_equal(out[1:].numpy(), qdd[1:].numpy())


def test_the_floor_is_the_deepest_in_contact_tip_distance_of_the_training_trajectories(data_dir):
    _, datamodule = build(_cfg(data_dir, "model=residual_wall"))
    arrays = datamodule.datasets[ENV].arrays
    train = np.isin(arrays["traj"], datamodule.splits[ENV].train) & (arrays["phi"] > 0.5)
    assert datamodule.normaliser.dist_floor.item() == float(arrays["tip_dist"][train].min())
    assert datamodule.normaliser.dist_floor.item() < 0  # MuJoCo's soft contact lets the tip sink a little
    test = datamodule.parts["test"]  # the test part carries what the wall reads, as recorded
    test_rows = np.isin(arrays["traj"], datamodule.splits[ENV].test)
    np.testing.assert_array_equal(test["tip_dist"].numpy(), arrays["tip_dist"][test_rows])
    assert "tip_dist" not in datamodule.parts["train"]  # where the wall never acts
    # what a rollout gives the wall at a state is what the dataset recorded there (exact observation: q = q_true)
    scene = build_scene(datamodule.envs[ENV])
    at_states = tip_distances(scene, mujoco.MjData(scene.model), arrays["q"][test_rows])
    np.testing.assert_array_equal(at_states, arrays["tip_dist"][test_rows])


def test_the_wall_stops_the_prior_sinking_into_the_plane_in_mujocos_closed_loop(data_dir):
    """A residual model whose residual is zero is the rigid-body prior; rolled out it sinks into the flat
    plane (no contact force holds it). With the wall it stays near the floor and tracks no worse."""
    module, datamodule = build(_cfg(data_dir, "model=residual_wall"))
    zero_residual(module)
    norm = module.normaliser
    walled = DynamicsModule.from_group(module, 0)
    plain = DynamicsModule.from_group(module, 0)
    plain.hparams["wall_hz"] = None  # its member's wall (MemberSpec.wall_hz)
    scene = build_scene(datamodule.envs[ENV])
    common = {
        "env_cfg": datamodule.envs[ENV],
        "arrays": datamodule.datasets[ENV].arrays,
        "trajectories": [int(datamodule.splits[ENV].test[0])],
    }
    sinking = evaluate_model(predict=network_predictor(plain, scene), **common)["trajectories"][0]
    held = evaluate_model(predict=network_predictor(walled, scene), **common)["trajectories"][0]
    floor_mm = -1e3 * norm.dist_floor.item()
    assert sinking["penetration_max_mm"] > floor_mm + 0.5  # the prior alone: ~mm into the plane
    assert held["penetration_max_mm"] < floor_mm + 0.05
    assert not held["diverged"]
    assert held["tracking_rms_mm"] < sinking["tracking_rms_mm"] + 0.05


@pytest.mark.parametrize("structure", ["residual", "contact_force"])
def test_a_run_with_the_wall_trains_as_one_without_it(tmp_path, data_dir, structure):
    trained = {}
    for model in (structure, f"{structure}_wall"):
        _, objects = run(tmp_path / model, data_dir, f"model={model}", "trainer.compile=false", "seed=4")
        assert objects["module"].member_walls() == [7.96 if model.endswith("_wall") else None]
        trained[model] = objects["module"].state_dict()
    assert set(trained[structure]) == set(trained[f"{structure}_wall"])
    for key, value in trained[structure].items():
        torch.testing.assert_close(trained[f"{structure}_wall"][key], value, rtol=0, atol=0, msg=key)


def test_runs_with_and_without_the_wall_train_in_one_group_each_as_alone(tmp_path, data_dir):
    """The wall is a member setting: ``residual`` and ``residual_wall`` of one seed are one group of two, train
    to the same weights (to float32 rounding), and each member's checkpoint and test metrics are its run's alone."""
    models = ("residual", "residual_wall")
    cfgs = [make_cfg(tmp_path / m, data_dir, f"model={m}", "trainer.compile=false", "seed=4") for m in models]
    assert member_group_key(cfgs[0]) == member_group_key(cfgs[1])
    together = train_group(cfgs)
    networks = [DynamicsModule.load(r["checkpoint"]) for r in together]
    assert [n.prior.get("wall_hz") for n in networks] == [None, 7.96]
    weights = [n.net.state_dict() for n in networks]
    for key, value in weights[0].items():  # float32 rounding: two members of one step are not bitwise alike
        torch.testing.assert_close(weights[1][key], value, rtol=1e-5, atol=1e-6, msg=key)
    for model, res in zip(models, together, strict=True):
        alone, _ = run(tmp_path / f"alone_{model}", data_dir, f"model={model}", "trainer.compile=false", "seed=4")
        assert res["group"]["members"] == 2 and alone["group"]["members"] == 1
        assert (res["epochs_run"], res["best_epoch"]) == (alone["epochs_run"], alone["best_epoch"])
        assert res["best_val_mse"] == pytest.approx(alone["best_val_mse"], rel=1e-6)
        assert res["test"]["mse"] == pytest.approx(alone["test"]["mse"], rel=1e-6), model


def test_in_a_group_the_wall_lifts_its_own_members_rows_only(data_dir):
    """Every other test row moved 5 mm into the plane: the walled member's predictions are lifted there and
    equal its group of one bitwise; the unwalled member of the same seed (the same weights) keeps its own."""
    cfgs = [_cfg(data_dir, f"model={m}", "seed=4") for m in ("residual", "residual_wall")]
    _, datamodule = build(cfgs[1])
    batch = dict(datamodule.parts["test"])
    moved = torch.arange(len(batch["tip_dist"])) % 2 == 0
    batch["tip_dist"] = torch.where(moved, batch["tip_dist"] - 5e-3, batch["tip_dist"])
    pair, single = build_module(cfgs, datamodule), build_module(cfgs[1:], datamodule)
    assert pair.member_walls() == [None, 7.96] and single.member_walls() == [7.96]
    with torch.no_grad():
        both, alone = pair._predict(batch, pair.projected), single._predict(batch, single.projected)
    torch.testing.assert_close(both[1], alone[0], rtol=0, atol=0)
    lifted = (both[1] != both[0]).any(-1)
    above = batch["tip_dist"] >= datamodule.normaliser.dist_floor
    assert lifted[moved].any() and not lifted[above].any()  # the wall acts below the floor only
    assert bool((batch["phi"][lifted] > 0.5).all())  # and in contact
    plain = build_module(cfgs[:1], datamodule)
    with torch.no_grad():
        torch.testing.assert_close(both[0], plain._predict(batch, plain.projected)[0], rtol=0, atol=0)


def test_a_checkpoint_from_when_the_wall_was_the_priors_keeps_its_wall(data_dir):
    module, _ = build(_cfg(data_dir, "model=residual_wall"))
    hparams = dict(module.hparams)  # as pilot 4's checkpoints hold them: the wall in the prior, none a member's
    hparams["prior"] = {**hparams["prior"], "wall_hz": 7.96}
    hparams["members"] = [{k: v for k, v in m.items() if k != "wall_hz"} for m in hparams["members"]]
    old = MemberGroup(**hparams)
    assert old.member_walls() == [7.96] and DynamicsModule.from_group(old, 0).prior["wall_hz"] == 7.96


def test_a_structured_models_projection_moves_along_its_priors_mass_matrix(data_dir):
    """With a wrong prior (ε = 0.3) the correction is along M_prior⁻¹J_cᵀu (M_prior by numpy from the prior's
    terms), not MuJoCo's recorded M⁻¹J_cᵀu, and lifts s to the projection's margin."""
    projection = ("+model.projection.metric=mass", "+model.projection.warm_start_epochs=0")
    module, datamodule = build(_cfg(data_dir, "model=residual", "model.prior.error=0.3", *projection))
    zero_residual(module)  # the prior alone: in contact it accelerates the tip into the plane
    network = DynamicsModule.from_group(module, 0)
    test = datamodule.parts["test"]
    rows = np.flatnonzero(test["phi"].numpy() > 0.5)[:30]
    raw = {k: v[rows] for k, v in physical_inputs(datamodule, part="test").items()}
    geometry = {k: test[k][rows].double().numpy() for k in ("u", "phi", "jc", "minv_a", "jdot_qd")}
    scene = build_scene(datamodule.envs[ENV])
    projected = network_predictor(network, scene)(**raw, **geometry)
    network.hparams["projection"] = None
    free = network_predictor(network, scene)(**raw, **geometry)
    minv, _ = rigid_body_prior(scene, error=0.3, seed=0).terms(raw["q"], raw["qd"])
    a = np.einsum("bij,bi->bj", geometry["jc"], geometry["u"])  # J_cᵀu
    prior_direction = np.einsum("bij,bj->bi", minv, a)
    moved = np.flatnonzero(np.abs(projected - free).max(axis=1) > 1e-3)
    assert len(moved) > 0
    for b in moved:
        step = projected[b] - free[b]
        cosine = step @ prior_direction[b] / np.linalg.norm(step) / np.linalg.norm(prior_direction[b])
        recorded = step @ geometry["minv_a"][b] / np.linalg.norm(step) / np.linalg.norm(geometry["minv_a"][b])
        assert cosine > 1 - 1e-6 and recorded < 1 - 1e-3  # the recorded direction is off by ~0.2 % here
    s = np.einsum("bi,bi->b", geometry["u"], np.einsum("bij,bj->bi", geometry["jc"], projected))
    assert (s[moved] > 0).all()


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("model.prior.wall_hz=0", "model.prior.wall_hz = 0"),
        ("model.prior.wall_hz=-5", "model.prior.wall_hz = -5"),
        ("model.prior.wall_hz=true", "model.prior.wall_hz = True"),
    ],
)
def test_a_bad_wall_is_refused(override, message):
    with pytest.raises(ConfigError, match=message.replace("+", r"\+")):
        check_config(compose_train(*TINY_ENV, "model=residual_wall", override))


def test_a_wall_without_a_prior_model_is_refused():
    with pytest.raises(ConfigError, match="belongs to a model on the prior"):
        check_config(compose_train(*TINY_ENV, "model=rigid_body", "+model.prior.wall_hz=20"))


def test_a_structured_checkpoint_from_before_the_wall_loads_without_a_floor():
    old = Normaliser(25, 7, prior=True).state_dict()
    del old["dist_floor"]  # what a checkpoint written before the wall holds
    norm = Normaliser(25, 7, prior=True)
    norm.load_state_dict(old)  # strict: every other key as before
    assert norm.dist_floor.item() == -math.inf  # no row is below it: the wall can never act
    with pytest.raises(RuntimeError, match="r_mean"):
        Normaliser(25, 7, prior=True).load_state_dict({k: v for k, v in old.items() if k != "r_mean"})
