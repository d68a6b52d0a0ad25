"""Trivial baselines: closed-form fits against numpy, the rigid-body model against MuJoCo itself."""

import mujoco
import numpy as np
import pytest
import torch
from helpers.configs import TINY_ENV, compose_train, flat_to_incline_datamodule, run

import pgnn.modules.baselines as baselines
from pgnn.data.datamodule import ContactDataModule
from pgnn.errors import ConfigError
from pgnn.modules.scoring import score_predictions, score_test_outputs
from pgnn.sim import build_scene, rigid_body_qdd


@pytest.fixture(scope="module")
def dm(data_dir) -> ContactDataModule:
    return flat_to_incline_datamodule(data_dir)  # trained on the flat plane, tested on the 45° one


def _raw(dm: ContactDataModule, env: str, part: str) -> dict[str, np.ndarray]:
    a = dm.datasets[env].arrays
    mask = np.isin(a["traj"], getattr(dm.splits[env], part))
    return {k: v[mask] for k, v in a.items()}


@pytest.mark.parametrize("name", baselines.BASELINES)
def test_baseline_configs_compose_on_ffnn(name):
    model = compose_train(f"model={name}").model
    assert model.baseline == name and model.name == name and model.use_penalty is False
    assert model.net.in_dim == 25 and "optimizer" in model and "loss" in model
    assert compose_train("model=ffnn").model.baseline is None and compose_train("model=pgnn").model.baseline is None


def test_linear_is_numpys_minimum_norm_least_squares_on_a_rank_deficient_batch():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(40, 5))
    x = np.concatenate([x, np.zeros((40, 1)), x[:, :1]], axis=1)  # a constant column and a duplicate
    y = rng.normal(size=(40, 3))
    weight, bias = baselines.fit_linear(torch.from_numpy(x).float(), torch.from_numpy(y).float())
    design = np.concatenate([x.astype(np.float32).astype(np.float64), np.ones((40, 1))], axis=1)
    expected, *_ = np.linalg.lstsq(design, y.astype(np.float32).astype(np.float64), rcond=None)
    np.testing.assert_allclose(torch.cat([weight, bias[None]]).numpy(), expected, rtol=1e-9, atol=1e-12)
    assert weight[5].abs().max() < 1e-12 and torch.allclose(weight[0], weight[6])  # minimum norm: shared, not split


def test_linear_recovers_an_exactly_linear_target():
    rng = np.random.default_rng(1)
    x = torch.from_numpy(rng.normal(size=(200, 25)))
    x[:, 21] = 0.0  # u_x on a flat plane
    true_w, true_b = torch.from_numpy(rng.normal(size=(25, 7))), torch.from_numpy(rng.normal(size=7))
    y = x @ true_w + true_b
    weight, bias = baselines.fit_linear(x, y)
    torch.testing.assert_close(baselines.predict_linear(x, weight, bias), y, rtol=0, atol=1e-12)
    keep = torch.arange(25) != 21
    torch.testing.assert_close(weight[keep], true_w[keep], rtol=0, atol=1e-12)
    torch.testing.assert_close(bias, true_b, rtol=0, atol=1e-12)
    assert weight[21].abs().max() < 1e-12


def test_constant_is_the_training_mean_with_nmse_one_on_the_training_data(dm):
    train = _raw(dm, "flat_horizontal", "train")["qdd"]
    pred = baselines.predict_baseline("constant", dm, part="train").numpy()
    np.testing.assert_allclose(pred, np.broadcast_to(train.mean(0), train.shape), rtol=1e-6, atol=1e-5)
    nmse = np.mean(((pred - train) ** 2).mean(0) / train.var(0))
    assert nmse == pytest.approx(1.0, abs=1e-6)
    test = _raw(dm, "incline_horizontal", "test")["qdd"]  # and on the (transfer) test set, as scored
    metrics = baselines.fit_and_test_baseline("constant", dm)
    expected = np.mean(((train.mean(0) - test) ** 2).mean(0) / test.var(0))
    assert metrics["nmse"] == pytest.approx(expected, rel=1e-5)


def test_rigid_body_is_mujocos_forward_dynamics_without_the_contact(dm):
    env = dm.envs["incline_horizontal"]
    a = dm.datasets["incline_horizontal"].arrays  # exact observation: q = q_true, ... qdd = qdd_true
    scene = build_scene(env)
    qdd = rigid_body_qdd(scene, q=a["q"], qd=a["qd"], tau=a["tau"])
    assert np.array_equal(rigid_body_qdd(env, q=a["q"][:5], qd=a["qd"][:5], tau=a["tau"][:5]), qdd[:5])

    # MuJoCo itself: mj_forward on the full scene, motors driven by tau; qacc_smooth is its
    # unconstrained acceleration, qacc (the recorded label) the one with contact.
    data = mujoco.MjData(scene.model)
    smooth, qacc = np.empty_like(qdd), np.empty_like(qdd)
    for b in range(len(qdd)):
        data.qpos[:], data.qvel[:], data.ctrl[:] = a["q"][b], a["qd"][b], a["tau"][b]
        mujoco.mj_forward(scene.model, data)
        smooth[b], qacc[b] = data.qacc_smooth, data.qacc
    np.testing.assert_allclose(qdd, smooth, rtol=0, atol=1e-9)
    np.testing.assert_allclose(qacc, a["qdd_true"], rtol=0, atol=1e-9)

    error = np.abs(qdd - a["qdd_true"]).max(1)
    free = (a["phi"] == 0) & (a["tip_dist"] > 0)
    assert free.sum() > 500 and (~free).sum() > 50
    assert error[free].max() < 1e-9
    assert np.median(error[~free]) > 1.0  # rad/s^2: what the contact force does
    # Joint damping belongs to the contact-free robot: without qfrc_passive, free samples miss.
    undamped = qdd - np.linalg.solve(_mass(scene, a["q"]), (scene.model.dof_damping * a["qd"])[..., None])[..., 0]
    assert np.abs(undamped - a["qdd_true"])[free].max() > 1e-3


def _mass(scene, q: np.ndarray) -> np.ndarray:
    data, out = mujoco.MjData(scene.model), np.zeros((len(q), scene.model.nv, scene.model.nv))
    for b in range(len(q)):
        data.qpos[:] = q[b]
        mujoco.mj_forward(scene.model, data)
        mujoco.mj_fullM(scene.model, data, out[b])
    return out


def test_baselines_are_scored_as_networks_are_in_each_test_envs_scene(dm, monkeypatch):
    built = []
    real = dm.scene
    monkeypatch.setattr(dm, "scene", lambda name: built.append(name) or real(name))
    out = baselines.baseline_test_outputs("rigid_body", dm)
    assert built == ["incline_horizontal"]
    metrics = score_test_outputs(out)
    assert set(metrics) == {*score_predictions(out, second_order=False), "per_env"}
    assert list(metrics["per_env"]) == [dm.env_names.index("incline_horizontal")]
    assert metrics["per_env"][1]["nmse"] == metrics["nmse"] and metrics["n_samples"] == 1000  # every trajectory

    test = _raw(dm, "incline_horizontal", "test")
    free = test["phi"] == 0
    assert 0 < free.sum() < 1000
    raw = rigid_body_qdd(build_scene(dm.envs["incline_horizontal"]), q=test["q"], qd=test["qd"], tau=test["tau"])
    np.testing.assert_allclose(out["qdd_pred"].numpy(), raw, rtol=1e-6, atol=1e-5)  # float32 of the same rows
    assert np.abs(raw - test["qdd_true"])[free].max() < 1e-9
    assert metrics["mse_free"] < 1e-10 < 1e-3 < metrics["mse_contact"]

    for name in ("constant", "linear"):
        scores = baselines.fit_and_test_baseline(name, dm)
        assert set(scores) == set(metrics) and np.isfinite(scores["nmse"])
    with pytest.raises(ConfigError, match="allowed: constant, linear, rigid_body"):
        baselines.fit_and_test_baseline("oracle", dm)


def test_python_m_pgnn_train_model_constant_scores_the_mean_shift_over_the_test_variance(tmp_path, data_dir):
    """``model=constant`` through ``pgnn.train``: nmse = mean_j (1 + (train mean_j - test mean_j)² / test var_j).

    Computed here in numpy from the raw arrays of the split (a constant predictor at the *test*
    mean would score exactly 1); no epochs, no checkpoint.
    """
    results, _ = run(tmp_path, data_dir, "model=constant")
    cfg = compose_train(f"paths.data_dir={data_dir}", *TINY_ENV)
    split = ContactDataModule(
        envs=cfg.scenario.envs, train=["flat_horizontal"], test=["flat_horizontal"], data_dir=data_dir
    )
    split.setup("fit")
    train, test = _raw(split, "flat_horizontal", "train"), _raw(split, "flat_horizontal", "test")
    shift = (train["qdd"].mean(0) - test["qdd"].mean(0)) ** 2 / test["qdd"].var(0)
    assert results["test"]["nmse"] == pytest.approx(float(np.mean(1 + shift)), rel=1e-4)
    assert results["model"] == "constant" and results["baseline"] == "constant"
    assert results["epochs_run"] == 0 and results["checkpoint"] == "" and results["training_step"]["kind"] == "none"
