"""model=projected: predictions projected onto the constraint in the forward pass, trained end to end."""

from __future__ import annotations

import pytest
import torch
from helpers.configs import make_cfg, run

from pgnn import training
from pgnn.modules import losses
from pgnn.modules.checkpoint import read_checkpoint
from pgnn.modules.dynamics_module import DynamicsModule


@pytest.fixture(scope="module")
def projected_run(tmp_path_factory, data_dir):
    out = tmp_path_factory.mktemp("projected")
    return run(out, data_dir, "model=projected")


def test_no_in_contact_test_sample_violates(projected_run):
    results, objects = projected_run
    assert results["model"] == "projected" and results["test"]["n_contact"] > 0
    assert results["test"]["violation_rate"] == 0.0 and results["test"]["violation_mean"] == 0.0
    out = objects["module"].test_outputs[0]
    s = losses.contact_acceleration(qdd=out["qdd_pred"].double(), u=out["u"].double(), jc=out["jc"].double())
    assert float(s[out["phi"] > 0.5].min()) > 0  # recomputed here in float64: every one at or above the surface


def test_the_checkpoint_predicts_projected_accelerations_given_jc_and_minv_a(projected_run, data_dir):
    results, objects = projected_run
    model = DynamicsModule.load(results["checkpoint"])
    assert model.projection == "mass"
    dm = objects["datamodule"]
    a = dm.datasets["flat_horizontal"].arrays
    rows = {k: torch.from_numpy(a[k][:200]).float() for k in ("q", "qd", "tau", "u", "phi", "jc", "minv_a")}
    with pytest.raises(ValueError, match="needs jc and minv_a"):
        model.predict(rows["q"], rows["qd"], rows["tau"], rows["u"], rows["phi"])
    qdd = model.predict(
        rows["q"], rows["qd"], rows["tau"], rows["u"], rows["phi"], jc=rows["jc"], minv_a=rows["minv_a"]
    )
    s = losses.contact_acceleration(qdd=qdd, u=rows["u"], jc=rows["jc"])
    assert bool((s[rows["phi"] > 0.5] > 0).all())


def test_recorded_minv_a_is_the_mass_matrix_solve_of_jc_transpose_u(projected_run):
    import mujoco
    import numpy as np

    from pgnn.sim import build_scene

    _, objects = projected_run
    dm = objects["datamodule"]
    a = dm.datasets["flat_horizontal"].arrays
    scene = build_scene(dm.envs["flat_horizontal"])
    data = mujoco.MjData(scene.model)
    mass = np.zeros((scene.model.nv, scene.model.nv))
    for i in range(0, 1000, 97):
        data.qpos[:] = a["q_true"][i]
        mujoco.mj_forward(scene.model, data)
        mujoco.mj_fullM(scene.model, data, mass)
        expected = np.linalg.solve(mass, a["jc"][i].T @ a["u"][i])
        np.testing.assert_allclose(a["minv_a"][i], expected, rtol=1e-9, atol=1e-12)


def test_warm_start_trains_as_the_ffnn_and_a_projected_member_leaves_its_group_alone(tmp_path, data_dir):
    # projection off for both epochs: the same training (and validation) as the FFNN of the seed
    warm = make_cfg(tmp_path / "warm", data_dir, "model=projected", "model.projection.warm_start_epochs=2")
    ffnn = make_cfg(tmp_path / "ffnn", data_dir, "model=ffnn")
    warm_results, ffnn_results = training.train_group([warm, ffnn])
    alone, _ = run(tmp_path / "alone", data_dir, "model=ffnn")
    assert warm_results["best_val_mse"] == pytest.approx(ffnn_results["best_val_mse"], rel=1e-6)
    assert ffnn_results["test"]["mse"] == pytest.approx(alone["test"]["mse"], rel=1e-6)
    assert warm_results["test"]["violation_rate"] == 0.0  # tested with the projection
    a = read_checkpoint(warm_results["checkpoint"])["state_dict"]
    b = read_checkpoint(ffnn_results["checkpoint"])["state_dict"]
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=1e-6, atol=1e-7)
