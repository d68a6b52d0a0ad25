"""Closed- and open-loop rollouts of a dynamics model: the harness measures the model, not itself.

MuJoCo's own forward dynamics, run through the harness, must reproduce MuJoCo's simulation
(``rollout``, an independent ``mj_step`` loop); wrong models must score clearly worse; the
penetration and divergence measures are checked on hand-worked numbers.

Small, fast set-up: two 1 s vertical circles (contact and free motion, two contact switches
each) after a 0.5 s settling phase.
"""

from __future__ import annotations

import dataclasses
import json

import mujoco
import numpy as np
import pytest
from helpers.configs import compose_generate
from helpers.worlds import simulated

from pgnn.errors import ConfigError
from pgnn.sim import build_scene, plan_joint_path, rollout, sample_circles
from pgnn.sim.controller import ComputedTorque
from pgnn.sim.evaluation import evaluate_model
from pgnn.sim.harness import closed_loop, mujoco_predictor
from pgnn.sim.plane import Plane
from pgnn.sim.reference import reference_trajectory
from pgnn.sim.scores import height_trace, penetration, time_to_divergence

N_TRAJ = 2


@pytest.fixture(scope="module")
def world():
    env = compose_generate(
        "env=flat_vertical", "regime=fast", f"env.n_trajectories={N_TRAJ}", "env.sim.settle_s=0.5"
    ).env
    scene, circles, recorded, arrays = simulated(env, N_TRAJ)
    return env, scene, circles, recorded, arrays


@pytest.fixture(scope="module")
def references(world):
    env, scene, circles, recorded, _ = world
    return [
        reference_trajectory(scene=scene, env_cfg=env, circle=c, recorded=r)
        for c, r in zip(circles, recorded, strict=True)
    ]


@pytest.fixture(scope="module")
def truth_report(world):
    env, scene, _, _, arrays = world
    return evaluate_model(
        predict=mujoco_predictor(scene), env_cfg=env, arrays=arrays, trajectories=range(N_TRAJ), scene=scene
    )


# Tolerance of "~0": MuJoCo's step and the harness's differ only in the order of floating-point
# operations (MuJoCo factorises M + h D sparsely, the harness solves it densely), ~1e-16 relative
# per step; measured: tracking 6e-14 mm, open-loop q 5e-17 rad at 100 steps. Integrating the same
# q̈ with plain q̇ += h q̈ (ignoring MuJoCo's implicit joint damping) scores 5e-3 mm and 7e-5 rad,
# so these bounds catch any integration that differs from MuJoCo's.
TRACKING_TOL_MM = 1e-6
OPEN_LOOP_TOL_RAD = 1e-12


def test_mujoco_dynamics_through_the_harness_reproduce_mujoco(world, references, truth_report):
    env, scene, _, recorded, _ = world
    for m in truth_report["trajectories"]:
        assert m["tracking_rms_mm"] < TRACKING_TOL_MM, m
        assert m["tracking_max_mm"] < TRACKING_TOL_MM, m
        assert not m["diverged"] and not m["blew_up"] and m["time_to_divergence_s"] is None
        for horizon in ("1", "10", "100"):
            assert m["open_loop_q_rms_rad"][horizon] < OPEN_LOOP_TOL_RAD, m
        assert m["penetration_max_mm"] > 1.0  # the lower half of the circle presses into the plane
    json.dumps(truth_report, allow_nan=False)

    # Against the samples of rollout() itself (an independent mj_step loop), not the harness's reference.
    truth, seen = mujoco_predictor(scene), []

    def recording(q, qd, tau, u, phi, **contact):
        seen.append({"q": q.copy(), "u": u.copy(), "phi": phi.copy(), **{k: v.copy() for k, v in contact.items()}})
        return truth(q, qd, tau, u, phi, **contact)

    runs = closed_loop(predict=recording, scene=scene, env_cfg=env, references=references)
    for run, ref, rec in zip(runs, references, recorded, strict=True):
        rows = np.arange(len(rec["t"])) * ref.substeps
        np.testing.assert_allclose(run.q[rows], rec["q_true"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(run.qd[rows], rec["qd_true"], rtol=0, atol=1e-10)
        np.testing.assert_allclose(run.tau[rows], rec["tau_true"], rtol=0, atol=1e-9)
        np.testing.assert_allclose(run.tip[rows], rec["tip_pos"], rtol=0, atol=1e-12)
        # The model saw the contact inputs that the data generation recorded at those states (a
        # projected model's J_c, M⁻¹J_cᵀu and J̇_c q̇ included), all rows of each batch in trajectory order.
        seen_at = {key: np.stack([seen[k][key][run.index] for k in rows]) for key in seen[0]}
        np.testing.assert_array_equal(seen_at["phi"], rec["phi"])
        for key, atol in (("u", 1e-12), ("jc", 1e-12), ("minv_a", 1e-9), ("jdot_qd", 1e-9)):
            np.testing.assert_allclose(seen_at[key], rec[key], rtol=0, atol=atol, err_msg=key)
        # The recorded penetration (tip_dist < 0, 100 Hz) is what the 1 kHz run reaches, to within one sample's motion.
        worst_recorded = -rec["tip_dist"].min() * 1e3
        worst_run = (scene.plane.surface_centre[2] - run.tip[:, 2]).max() * 1e3  # flat plane: depth = z0 - z
        assert worst_recorded <= worst_run + 1e-9 and worst_run - worst_recorded < 0.2


def test_a_dithered_trajectory_is_checked_with_its_dither_and_rolled_out_without(world):
    # excitation=dither: the recorded torques are the controller's plus a seeded dither. The check that
    # data and config agree re-simulates with the dither (without it the data would be refused); the
    # reference a model is scored against is MuJoCo under the controller alone from the recorded start.
    env = compose_generate(
        "env=flat_vertical", "regime=fast", "excitation=dither", f"env.n_trajectories={N_TRAJ}", "env.sim.settle_s=0.5"
    ).env
    scene = build_scene(env)
    (circle, _) = sample_circles(env.circle, plane=scene.plane, n_trajectories=N_TRAJ, seed=int(env.seed))
    q_way, q_start = plan_joint_path(scene, circle, env)
    recorded = rollout(scene, circle, env, q_waypoints=q_way, q_start=q_start)[0]
    ref = reference_trajectory(scene=scene, env_cfg=env, circle=circle, recorded=recorded)
    rows = np.arange(len(recorded["t"])) * ref.substeps
    np.testing.assert_array_equal(ref.q[0], recorded["q_true"][0])
    assert np.abs(ref.q[rows] - recorded["q_true"]).max() > 1e-6  # the dither moved the recorded path
    # the same task as without excitation (circle, joint path), and the torque is the controller's alone
    env_none, _, circles_none, recorded_none, _ = world
    ref_none = reference_trajectory(scene=scene, env_cfg=env_none, circle=circles_none[0], recorded=recorded_none[0])
    np.testing.assert_array_equal(ref.q_d, ref_none.q_d)
    data = mujoco.MjData(scene.model)
    controller = ComputedTorque.from_config(env.controller, torque_limits=scene.torque_limits)
    for k in range(0, ref.n_steps, 97):
        data.qpos[:], data.qvel[:] = ref.q[k], ref.qd[k]
        mujoco.mj_forward(scene.model, data)
        np.testing.assert_allclose(
            ref.tau[k], controller(scene.model, data, ref.q_d[k], ref.qd_d[k], ref.qdd_d[k])[0], atol=1e-9
        )
    # and MuJoCo through the harness follows it, as for undithered data
    (run,) = closed_loop(predict=mujoco_predictor(scene), scene=scene, env_cfg=env, references=[ref])
    np.testing.assert_allclose(run.q, ref.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(run.tip, ref.tip, rtol=0, atol=1e-12)


def test_contact_inputs_and_tip_heights_at_the_models_own_states(world, references):
    """A biased model leaves MuJoCo's path; what the harness hands it is still MuJoCo's geometry at its own state."""
    env, scene, *_ = world
    assert float(env.phi.tolerance) == 0.0  # phi = 1 exactly while the collision sphere is in the plane
    model, data = scene.model, mujoco.MjData(scene.model)
    truth, seen = mujoco_predictor(scene), []

    def offset(q, qd, tau, u, phi, **contact):
        seen.append({"q": q.copy(), "qd": qd.copy(), "u": u.copy(), "phi": phi.copy(), **contact})
        return truth(q, qd, tau, u, phi) + 0.5

    runs = closed_loop(predict=offset, scene=scene, env_cfg=env, references=references)
    surface_z = scene.plane.surface_centre[2]  # flat plane: height above it = z - surface_z
    radius = model.geom_size[scene.tip_geom][0]
    mass = np.zeros((model.nv, model.nv))
    for run, ref in zip(runs, references, strict=True):
        assert run.blow_up_step is None and np.abs(run.q - ref.q).max() > 1e-3  # not MuJoCo's states
        tip_height, sphere_bottom = np.empty(len(run.q)), np.empty(len(run.q))
        for k, q in enumerate(run.q):
            data.qpos[:] = q
            mujoco.mj_kinematics(model, data)
            tip_height[k] = data.site_xpos[scene.tip_site][2] - surface_z
            sphere_bottom[k] = data.geom_xpos[scene.tip_geom][2] - radius - surface_z
        trace = height_trace(run=run, reference=ref, plane=scene.plane)
        np.testing.assert_allclose(trace["model_height_m"], tip_height[:: ref.substeps], rtol=0, atol=5.1e-7)
        contact_steps = 0
        for k in range(ref.n_steps):
            seen_k = {key: value[run.index] for key, value in seen[k].items()}
            np.testing.assert_array_equal(seen_k["q"], run.q[k])
            assert seen_k["phi"] == float(sphere_bottom[k] < 0), k
            if not seen_k["phi"]:
                assert not seen_k["jc"].any() and not seen_k["minv_a"].any() and not seen_k["jdot_qd"].any()
                continue
            contact_steps += 1
            np.testing.assert_allclose(seen_k["u"], scene.plane.normal, rtol=0, atol=1e-12)
            # M⁻¹J_cᵀu from a dense solve with MuJoCo's M at that state, not its sparse factorisation
            data.qpos[:], data.qvel[:] = seen_k["q"], seen_k["qd"]
            mujoco.mj_forward(model, data)
            mujoco.mj_fullM(model, data, mass)
            expected = np.linalg.solve(mass, seen_k["jc"].T @ seen_k["u"])
            np.testing.assert_allclose(seen_k["minv_a"], expected, rtol=1e-9, atol=1e-12)
        assert 0.2 * ref.n_steps < contact_steps < 0.8 * ref.n_steps  # the circle presses in and lifts off


def test_tip_height_trace_at_the_sample_rate(world, truth_report):
    env, scene, _, recorded, _ = world
    surface_z = scene.plane.surface_centre[2]
    for m, rec in zip(truth_report["trajectories"], recorded, strict=True):
        trace, n = m["trace"], len(rec["t"])
        assert set(trace) == {"t_s", "reference_height_m", "model_height_m"}
        assert all(len(v) == n + 1 for v in trace.values())  # the recorded samples' instants and the end
        np.testing.assert_allclose(trace["t_s"][:n], rec["t"], rtol=0, atol=1e-12)
        assert trace["t_s"][-1] == pytest.approx(float(env.period_s))
        reference, model = np.array(trace["reference_height_m"]), np.array(trace["model_height_m"])
        np.testing.assert_allclose(reference[:n], rec["tip_pos"][:, 2] - surface_z, rtol=0, atol=5.1e-7)
        np.testing.assert_array_equal(model, reference)  # MuJoCo's dynamics through the harness: MuJoCo's tip
        contact = rec["phi"] > 0.5
        assert contact.any() and (~contact).any()
        # in contact the apex is in the plane, by at most a few mm (the press depth); free, it is above it
        assert np.all(reference[:n][contact] < 0) and np.all(reference[:n][contact] > -5e-3)
        assert np.all(reference[:n][~contact] >= 0)


def test_wrong_models_score_clearly_worse(world, truth_report):
    env, scene, _, _, arrays = world
    truth = mujoco_predictor(scene)

    def offset(q, qd, tau, u, phi, **contact):
        return truth(q, qd, tau, u, phi) + 0.5  # rad/s^2 on every joint

    def frozen(q, qd, tau, u, phi, **contact):
        return np.zeros_like(q)

    biased = evaluate_model(predict=offset, env_cfg=env, arrays=arrays, trajectories=range(N_TRAJ), scene=scene)
    zero = evaluate_model(predict=frozen, env_cfg=env, arrays=arrays, trajectories=range(N_TRAJ), scene=scene)
    exact = truth_report["mean"]
    # A constant 0.5 rad/s^2 error is a steady disturbance the PD loop holds to e = 0.5 / Kp ~ 3e-3 rad: mm at the tip.
    assert biased["mean"]["tracking_rms_mm"] > 0.5 > 1e5 * exact["tracking_rms_mm"]
    # Open loop from the true state: q error = 0.5 t^2 / 2 for the explicit part (100 ms: 2.5e-3 rad).
    assert biased["mean"]["open_loop_q_rms_rad"]["100"] == pytest.approx(0.5 * 0.1**2 / 2, rel=0.2)
    assert biased["mean"]["open_loop_q_rms_rad"]["1"] > 1e5 * OPEN_LOOP_TOL_RAD
    # q̈ = 0 ignores gravity and the controller: the tip leaves the path within the circle.
    assert zero["mean"]["diverged_fraction"] == 1.0
    assert all(0 < m["time_to_divergence_s"] < 1.0 for m in zero["trajectories"])
    assert zero["mean"]["tracking_rms_mm"] > 50.0


def test_non_finite_predictions_count_as_diverged_without_crashing(world):
    env, scene, _, _, arrays = world
    truth = mujoco_predictor(scene)
    calls = {"n": 0}

    def blows_up(q, qd, tau, u, phi, **contact):
        qdd = truth(q, qd, tau, u, phi)
        calls["n"] += 1
        # From closed-loop step 50 on, row 0 is NaN in every batch of more than one row: trajectory 0
        # in the closed loop (then only trajectory 1 runs, alone) and the first start of each open loop.
        if calls["n"] > 50 and len(q) > 1:
            qdd[0] = np.nan
        return qdd

    report = evaluate_model(predict=blows_up, env_cfg=env, arrays=arrays, trajectories=range(N_TRAJ), scene=scene)
    first, second = report["trajectories"]
    assert first["blew_up"] and first["diverged"] and first["tracking_rms_mm"] is None
    assert first["blow_up_time_s"] == pytest.approx(0.050)
    assert first["time_to_divergence_s"] == pytest.approx(0.051)  # state 51 is the first that does not exist
    assert not second["blew_up"] and second["tracking_rms_mm"] < TRACKING_TOL_MM
    assert report["mean"]["blew_up_fraction"] == 0.5 and report["mean"]["diverged_fraction"] == 0.5
    assert first["open_loop_q_rms_rad"]["1"] is None and report["mean"]["open_loop_q_rms_rad"]["1"] is None
    json.dumps(report, allow_nan=False)  # non-finite numbers come out as None


def test_penetration_on_hand_made_tip_paths():
    flat = Plane(centre=np.array([0.5, 0.0, 0.25]), size=np.array([0.4, 0.4, 0.1]), incline_deg=0.0)
    z0 = 0.3  # surface = centre + half thickness
    tip = np.array([[0.5, 0.0, z0 + 0.01], [0.5, 0.0, z0 - 0.001], [0.5, 0.1, z0 - 0.002], [0.5, 0.0, z0]])
    # depths 0, 1, 2, 0 mm; trapezoid with h = 0.001 s: 0.001 (0.5 + 1.5 + 1) = 0.003 mm s
    assert penetration(tip=tip, plane=flat, timestep=0.001) == pytest.approx((2.0, 0.003))
    # Below the surface's height but beside the box: nothing is penetrated. NaN (blown up): nothing either.
    beside = np.array([[0.9, 0.0, z0 - 0.05], [np.nan, np.nan, np.nan]])
    assert penetration(tip=beside, plane=flat, timestep=0.001) == (0.0, 0.0)
    # 45 deg incline: depth is along the normal, a point 1 mm straight below the surface is 1/sqrt 2 mm deep.
    incline = Plane(centre=np.array([0.5, 0.0, 0.25]), size=np.array([0.4, 0.4, 0.1]), incline_deg=45.0)
    under = incline.surface_centre - np.array([0.0, 0.0, 0.001])
    depth, integral = penetration(tip=under[None], plane=incline, timestep=0.001)
    assert depth == pytest.approx(1 / np.sqrt(2)) and integral == 0.0


def test_time_to_divergence_on_hand_made_errors():
    error = np.array([0.0, 0.01, 0.049, 0.05, 0.2, 0.0])
    assert time_to_divergence(error=error, timestep=0.01) == pytest.approx(0.03)
    assert time_to_divergence(error=error[:3], timestep=0.01) is None
    assert time_to_divergence(error=np.array([0.0, np.nan]), timestep=0.01) == pytest.approx(0.01)


def test_data_from_another_config_or_unsupported_integrator_is_refused(world):
    env, scene, circles, recorded, _ = world
    tampered = {k: v.copy() for k, v in recorded[0].items()}
    tampered["q_true"][5, 3] += 1e-6
    with pytest.raises(ConfigError, match="does not come from this env config"):
        reference_trajectory(scene=scene, env_cfg=env, circle=circles[0], recorded=tampered)

    rk4 = mujoco.MjModel.from_xml_string(scene.xml)
    rk4.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    other = dataclasses.replace(scene, model=rk4)
    with pytest.raises(ConfigError, match="allowed: euler, implicitfast"):
        closed_loop(predict=mujoco_predictor(other), scene=other, env_cfg=env, references=[])
