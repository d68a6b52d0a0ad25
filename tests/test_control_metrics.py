"""The one-step and control metrics against hand-worked numbers, hand-derived contact dynamics and MuJoCo itself."""

import math

import mujoco
import numpy as np
import pytest
import torch
from helpers.configs import compose_train, flat_to_incline_datamodule
from omegaconf import OmegaConf

import pgnn.sim.authority as authority
from pgnn.data.datamodule import ContactDataModule
from pgnn.modules.baselines import baseline_test_outputs, physical_inputs
from pgnn.modules.predictors import baseline_predict
from pgnn.modules.scoring import pooled_nmse, score_predictions
from pgnn.sim import build_scene, mujoco_predictor
from pgnn.sim.harness import _kinematics, _Stepping
from pgnn.training.control import ControlTruth, control_scores

STATES = 16  # per env: the metrics' subsample, small to keep the tests fast


@pytest.fixture(scope="module")
def dm(data_dir) -> ContactDataModule:
    return flat_to_incline_datamodule(data_dir)  # trained on the flat plane, tested on the 45° one


def _authority(dm, env: str, rows: np.ndarray) -> authority.Authority:
    """``Authority`` at the raw rows ``rows`` of ``env``'s dataset (the recorded state and contact inputs)."""
    a = dm.datasets[env].arrays
    contact = {k: a[k][rows] for k in authority.CONTACT_KEYS}
    state = {k: a[k][rows] for k in ("q", "qd", "tau")}
    return authority.Authority(build_scene(dm.envs[env]), dm.envs[env], env, **state, contact=contact, count=len(rows))


def _spread(mask: np.ndarray, count: int = STATES) -> np.ndarray:
    rows = np.flatnonzero(mask)
    return rows[authority.spread_rows(len(rows), count)]


# ---- pure tensor metrics, on hand-worked numbers ----------------------------------------------


def _out(qdd_pred, qdd_true, *, phi, u, jc, **extra) -> dict:
    """A test set's outputs as ``score_predictions`` takes them, float32 as the networks' (pred = qdd_pred)."""
    qdd_pred, qdd_true = torch.tensor(qdd_pred, dtype=torch.float32), torch.tensor(qdd_true, dtype=torch.float32)
    n = len(qdd_true)
    return {
        "pred": qdd_pred,
        "y": qdd_true,
        "qdd_pred": qdd_pred,
        "qdd_true": qdd_true,
        "phi": torch.tensor(phi, dtype=torch.float32),
        "u": torch.tensor(u, dtype=torch.float32),
        "jc": torch.tensor(jc, dtype=torch.float32),
        "jdot_qd": torch.zeros(n, 3),
        "traj": torch.zeros(n, dtype=torch.int64),
        **{k: torch.tensor(v, dtype=torch.float32) for k, v in extra.items()},
    }


def test_pooled_nmse_weighs_a_degenerate_joint_by_its_variance():
    # joint 0: targets 0, 2 (variance 1), errors 1, -1 (MSE 1); joint 1: targets 0, 0.002 (variance 1e-6),
    # errors 0, 0.01 (MSE 5e-5): pooled (1 + 5e-5) / (1 + 1e-6); per-joint mean (1 + 50) / 2, ruled by joint 1
    true = [[0.0, 0.0], [2.0, 0.002]]
    pred = [[1.0, 0.0], [1.0, 0.012]]
    pooled = (1 + 5e-5) / (1 + 1e-6)
    assert pooled_nmse(torch.tensor(pred), torch.tensor(true)) == pytest.approx(pooled, rel=1e-6)
    jc = np.zeros((2, 3, 2))
    scores = score_predictions(_out(pred, true, phi=[1.0, 1.0], u=np.zeros((2, 3)), jc=jc), second_order=False)
    assert scores["nmse"] == pytest.approx(25.5, rel=1e-5)
    assert scores["nmse_pooled"] == pytest.approx(pooled, rel=1e-6)


def test_tip_acceleration_errors_on_hand_worked_numbers():
    # sample 0 in contact: J_c = [[1, 0], [0, 2], [0, 0]], u = x, Δq̈ = (1, 0): tip error (1, 0, 0), normal part 1
    # sample 1 free (J_c recorded as 0): J_tip = [[0, 0], [0, 0], [3, 0]], Δq̈ = (-1, 1): tip error (0, 0, -3)
    jc = np.zeros((2, 3, 2))
    jc[0] = [[1.0, 0.0], [0.0, 2.0], [0.0, 0.0]]
    j_tip = jc.copy()
    j_tip[1] = [[0.0, 0.0], [0.0, 0.0], [3.0, 0.0]]
    u = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    true = [[0.0, 0.0], [1.0, 0.0]]
    pred = [[1.0, 0.0], [0.0, 1.0]]
    scores = score_predictions(_out(pred, true, phi=[1.0, 0.0], u=u, jc=jc, j_tip=j_tip), second_order=False)
    assert scores["tip_acc_rms"] == pytest.approx(math.sqrt((1 + 9) / 2), rel=1e-6)
    assert scores["tip_acc_normal_rms"] == pytest.approx(1.0, rel=1e-6)
    without = score_predictions(_out(pred, true, phi=[1.0, 0.0], u=u, jc=jc), second_order=False)
    assert math.isnan(without["tip_acc_rms"])  # a free sample and no tip Jacobian: not silently J_c = 0
    free = score_predictions(_out(pred, true, phi=[0.0, 0.0], u=u, jc=jc, j_tip=j_tip), second_order=False)
    assert math.isnan(free["tip_acc_normal_rms"])


def test_tip_jacobian_moves_the_tip_site_as_mujoco_does(dm):
    """J_tip q̇ is the tip site's velocity: MuJoCo's finite difference of its position along q̇."""
    scene = build_scene(dm.envs["incline_horizontal"])
    a = dm.datasets["incline_horizontal"].arrays
    q, qd = a["q"][:3], a["qd"][:3]
    jac = authority.tip_jacobians(scene, q)
    data, h = mujoco.MjData(scene.model), 1e-6
    for b in range(3):
        tips = []
        for sign in (1, -1):
            data.qpos[:] = q[b] + sign * h * qd[b]
            mujoco.mj_kinematics(scene.model, data)
            tips.append(data.site_xpos[scene.tip_site].copy())
        np.testing.assert_allclose(jac[b] @ qd[b], (tips[0] - tips[1]) / (2 * h), rtol=1e-6, atol=1e-9)


# ---- tau_jacobian_error ----------------------------------------------------------------------


def test_rigid_body_has_no_tau_jacobian_error_in_free_motion(dm):
    env = "incline_horizontal"
    auth = _authority(dm, env, _spread(dm.datasets[env].arrays["phi"] < 0.5))
    errors = auth.jacobian_errors(baseline_predict("rigid_body", dm, env=env))
    assert errors.max() < 1e-9  # both M⁻¹ in free motion; FD round-off is ~1e-14 (the steps are exact: linear in τ)


def test_tau_jacobian_in_frictionless_contact_is_the_constrained_response(dm):
    """∂q̈/∂τ = M⁻¹ − M⁻¹J_nᵀ(J_n M⁻¹J_nᵀ + R)⁻¹J_n M⁻¹ with J_n = uᵀJ_c (condim 1), R MuJoCo's regulariser.

    R = 0 is the hard contact. MuJoCo's R = (1 − d)/d · A (A ≈ J_n M⁻¹J_nᵀ; impedance d between solimp's
    0.9 and 0.95), so the soft contact term is (1 − s) times the hard one with s = R/(A + R) ≤ 1 − 0.9:
    measured s ≈ 0.054 on these states, truth vs hard response ≈ 0.3 % relative (Frobenius).
    """
    env = "flat_horizontal"
    scene = build_scene(dm.envs[env])
    auth = _authority(dm, env, _spread(dm.datasets[env].arrays["phi"] > 0.5, 4))
    rigid = auth.jacobian_errors(baseline_predict("rigid_body", dm, env=env))
    model, data = scene.model, mujoco.MjData(scene.model)
    mass = np.zeros((model.nv, model.nv))
    for b in range(len(auth.rows)):
        data.qpos[:], data.qvel[:], data.ctrl[:] = (auth.state[k][b] for k in ("q", "qd", "tau"))
        mujoco.mj_forward(model, data)
        mujoco.mj_fullM(model, data, mass)
        m_inv = np.linalg.inv(mass)
        jn = auth.contact["u"][b] @ auth.contact["jc"][b]
        a = jn @ m_inv @ jn
        term = np.outer(m_inv @ jn, jn @ m_inv)
        assert data.nefc == 1  # the tip-plane contact, nothing else
        soft = m_inv - term / (a + data.efc_R[0])
        np.testing.assert_allclose(auth.truth[b], soft, rtol=0, atol=1e-9 * np.abs(soft).max())
        hard = m_inv - term / a
        s_max = 1 - float(dm.envs[env].plane.solimp[0])  # the softest impedance solimp allows
        assert np.linalg.norm(auth.truth[b] - hard) <= s_max * np.linalg.norm(term / a)
        hard_error = np.linalg.norm(term / a) / np.linalg.norm(hard)  # rigid_body (M⁻¹) against the hard contact
        assert (1 - s_max) * hard_error * 0.99 <= rigid[b] <= hard_error


def test_mujoco_scores_no_tau_jacobian_or_off_path_error(dm):
    env = "incline_horizontal"
    a = dm.datasets[env].arrays
    scene = build_scene(dm.envs[env])
    rows = np.concatenate([_spread(a["phi"] > 0.5, 8), _spread(a["phi"] < 0.5, 8)])
    auth = _authority(dm, env, rows)
    errors = auth.jacobian_errors(mujoco_predictor(scene))
    # mujoco_predictor clips ctrl at the torque limits, so a recorded torque at its limit moves one way only
    saturated = (np.abs(np.abs(auth.state["tau"]) - scene.torque_limits) < 1e-9).any(1)
    assert np.median(errors) < 1e-9 and errors[~saturated].max() < 1e-9 and (~saturated).sum() >= 8
    pred = auth.off_path_prediction(mujoco_predictor(scene))
    assert pooled_nmse(torch.from_numpy(pred), torch.from_numpy(auth.moved_qacc)) < 1e-18


def test_fd_step_is_far_below_the_compared_values(dm):
    """The truth is piecewise affine in τ (a QP's solution): steps 100x apart agree to round-off."""
    env = "flat_horizontal"
    auth = _authority(dm, env, _spread(dm.datasets[env].arrays["phi"] > 0.5, 4))
    model = authority.authority_model(auth.scene)
    s = auth.state
    for step in (authority.TAU_STEP / 10, authority.TAU_STEP * 10):
        other = authority.mujoco_tau_jacobian(model, s["q"], s["qd"], s["tau"], step=step)
        assert authority.relative_jacobian_error(other, auth.truth).max() < 1e-8


# ---- off the path ----------------------------------------------------------------------------


def test_moved_states_are_labelled_by_a_fresh_mj_forward_with_the_harness_features(dm):
    env = "incline_horizontal"  # in contact and free
    scene = build_scene(dm.envs[env])
    auth = _authority(dm, env, _spread(dm.datasets[env].arrays["phi"] > -1))
    fresh = mujoco.MjModel.from_xml_string(scene.xml)
    data = mujoco.MjData(fresh)
    stepping = _Stepping(scene, dm.envs[env])
    features = {k: np.zeros_like(v) for k, v in auth.moved_contact.items()}
    mass = np.zeros((7, 7))
    for b in range(len(auth.rows)):
        data = mujoco.MjData(fresh)
        data.qpos[:], data.qvel[:], data.ctrl[:] = (auth.moved[k][b] for k in ("q", "qd", "tau"))
        mujoco.mj_forward(fresh, data)
        np.testing.assert_allclose(auth.moved_qacc[b], data.qacc, rtol=1e-9, atol=1e-9)
        harness = mujoco.MjData(scene.model)
        _kinematics(scene.model, harness, auth.moved["q"][b], auth.moved["qd"][b])
        stepping.contact_and_mass(harness, features, b, mass)
    for k, v in features.items():
        np.testing.assert_array_equal(auth.moved_contact[k], v, err_msg=k)


def test_perturbations_are_seeded_sized_and_keep_contact_states_at_their_depth(dm):
    env = "flat_horizontal"
    rows = _spread(dm.datasets[env].arrays["phi"] > 0.5)
    first, again = _authority(dm, env, rows), _authority(dm, env, rows)
    np.testing.assert_array_equal(first.moved["q"], again.moved["q"])
    dq = first.moved["q"] - first.state["q"]
    dqd = first.moved["qd"] - first.state["qd"]
    assert 0.5 * authority.SIGMA_Q < dq.std() < 1.2 * authority.SIGMA_Q
    assert 0.5 * authority.SIGMA_QD < dqd.std() < 1.2 * authority.SIGMA_QD
    normal = np.einsum("bi,bij->bj", first.contact["u"], first.contact["jc"])  # uᵀJ_c
    np.testing.assert_allclose((normal * dq).sum(1), 0, atol=1e-15)
    np.testing.assert_allclose((normal * dqd).sum(1), 0, atol=1e-14)
    plane = first.scene.plane
    depth_change = plane.signed_distance(first.moved_contact["tip_pos"]) - dm.datasets[env].arrays["tip_dist"][rows]
    assert np.abs(depth_change).max() < 5e-6  # second order only: a few um (the data's depth spread is ~20 um)


# ---- wiring: what a run records --------------------------------------------------------------


def test_the_contact_jacobian_error_is_the_median_over_in_contact_states_alone():
    errors, phi = np.array([0.0, 0.0, 0.0, 0.5, 0.7]), np.array([0.0, 0.0, 0.0, 1.0, 1.0])
    label = np.array([[1.0, 0.0], [-1.0, 0.0]])
    scores = control_scores(errors, phi, label.copy(), label)
    assert scores["tau_jacobian_error"] == 0.0  # three of five states free
    assert scores["tau_jacobian_error_contact"] == pytest.approx(0.6)
    assert scores["off_path_nmse"] == 0.0
    assert math.isnan(control_scores(errors, np.zeros(5), label, label)["tau_jacobian_error_contact"])


def test_rigid_bodys_jacobian_error_is_its_contact_error_where_the_tip_touches(dm):
    control = ControlTruth(dm, count=8 * STATES)  # enough states that some are in contact
    scores = control.score(
        baseline_test_outputs("rigid_body", dm),
        lambda env, scene: baseline_predict("rigid_body", dm, env=env),
        second_order=False,
    )
    # the 45° test set is mostly free, where the contact-free prior is exact: the median over every state is ~0,
    # while in contact it misses the contact force's share of the response (a few per cent, as on the flat plane)
    (authority_45,) = control.authorities.values()  # the one test env
    phi = authority_45.contact["phi"]
    assert 0 < (phi > 0.5).sum() < 0.5 * phi.size
    assert scores["tau_jacobian_error"] < 1e-9
    assert 0.01 < scores["tau_jacobian_error_contact"] < 0.5


def test_test_authority_scores_every_env_and_the_whole_test_set(dm):
    control = ControlTruth(dm, count=STATES)
    scores = control.score(
        baseline_test_outputs("rigid_body", dm),
        lambda env, scene: baseline_predict("rigid_body", dm, env=env),
        second_order=False,
    )
    keys = ("nmse_pooled", "tip_acc_rms", "tip_acc_normal_rms", "tau_jacobian_error", "off_path_nmse")
    for metrics in (scores, *scores["per_env"].values()):
        assert all(isinstance(metrics[k], float) and math.isfinite(metrics[k]) for k in keys), metrics
    test = dm.parts["test"]
    free = test["phi"].numpy() < 0.5
    assert 0 < free.sum() < free.size  # the 45° plane: free and in-contact rows
    q = physical_inputs(dm, part="test")["q"][free]
    scene = build_scene(dm.envs["incline_horizontal"])  # the only test env
    assert test["j_tip"].dtype == torch.float64
    np.testing.assert_array_equal(test["j_tip"][free].numpy(), authority.tip_jacobians(scene, q))
    np.testing.assert_array_equal(test["j_tip"][~free].numpy(), test["jc"][~free].double().numpy())  # as batched


def test_a_runs_results_hold_the_control_metrics_and_what_the_run_is(tmp_path, data_dir):
    from helpers.configs import run

    results, _ = run(tmp_path, data_dir, "model=rigid_body")  # a baseline: no training, the same wiring
    keys = ("nmse_pooled", "tip_acc_rms", "tip_acc_normal_rms", "tau_jacobian_error", "off_path_nmse")
    for metrics in (results["test"], *results["test"]["per_env"].values()):
        assert all(math.isfinite(metrics[k]) for k in keys), metrics
    assert results["excitation"] == "none"  # the default: no torque dither in the data
    assert results["prior_error"] == compose_train("model=rigid_body").model.prior.error  # its prior's ε (0)
    assert OmegaConf.select(compose_train("model=ffnn"), "model.prior.error") is None  # no prior: null in results
    # rigid_body on the flat plane (always in contact) misses exactly the contact force: ~5 % of M⁻¹ (above)
    assert 0.01 < results["test"]["tau_jacobian_error"] < 0.1
