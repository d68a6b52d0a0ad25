"""The checks every generated dataset passes, whatever its regime (test_data_generation and test_regimes run them)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from pgnn.sim.plane import Plane


def check_contact_normal_and_free_samples(ds, env_cfg, *, max_depth: float = 0.001) -> None:
    """u is the plane normal in contact; u, J_c, J̇_c q̇ are zero in free motion; in contact the
    tip is at (or less than ``max_depth`` inside) the surface, or within env.phi.tolerance of it.

    The collision sphere's lowest point is the apex only while the cone is perpendicular to the
    plane; tilted by a few degrees (fast circles), the apex is up to r (1 - cos) = a few µm higher.
    """
    normal = Plane.from_config(env_cfg.plane).normal
    contact = ds.arrays["phi"] > 0.5
    assert np.abs(ds.arrays["u"][contact] - normal).max(initial=0.0) < 1e-9  # issue asks 1e-6
    assert np.abs(np.linalg.norm(ds.arrays["jc"][contact], axis=(1, 2))).min(initial=1.0) > 0.1
    for key in ("u", "jc", "jdot_qd"):
        assert not ds.arrays[key][~contact].any(), key
    assert np.all(ds.arrays["tip_dist"][contact] <= env_cfg.phi.tolerance + 1e-5)
    assert ds.arrays["tip_dist"][contact].min(initial=0.0) > -max_depth
    assert np.all(ds.arrays["tip_dist"][~contact] >= 0.0)


def _in_contact_or_near(model, data, tolerance: float) -> bool:
    if data.ncon > 0:
        return True
    if tolerance <= 0:
        return False
    plane = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "contact_plane")
    tip = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "cone_tip_collision")
    return mujoco.mj_geomDistance(model, data, plane, tip, tolerance, None) < tolerance


def check_labels_reproduce_on_scene_xml(ds, env_cfg, n: int = 20) -> None:
    """A fresh mj_forward on scene.xml at the true (q, qd, tau) gives the true label, and phi."""
    model = mujoco.MjModel.from_xml_path(str(ds.path / "scene.xml"))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(1)
    contact = np.flatnonzero(ds.arrays["phi"] > 0.5)
    free = np.flatnonzero(ds.arrays["phi"] < 0.5)
    picks = np.concatenate([rng.choice(idx, n) for idx in (contact, free) if len(idx)]).astype(int)
    for j in picks:
        data.qpos[:] = ds.arrays["q_true"][j]
        data.qvel[:] = ds.arrays["qd_true"][j]
        data.ctrl[:] = ds.arrays["tau_true"][j]
        mujoco.mj_forward(model, data)
        np.testing.assert_allclose(data.qacc, ds.arrays["qdd_true"][j], rtol=0, atol=1e-9)
        assert _in_contact_or_near(model, data, env_cfg.phi.tolerance) == (ds.arrays["phi"][j] > 0.5)


def check_torque_within_motor_limits(ds) -> None:
    """Every recorded torque within the Panda's motor limits."""
    limits = np.array([87, 87, 87, 87, 12, 12, 12])
    assert np.all(np.abs(ds.arrays["tau_true"]) <= limits + 1e-12)


def check_contact_jacobians_against_finite_differences(ds, n: int = 5) -> None:
    """J_c at the recorded contact point, and J̇_c q̇ against central differences of J_c along q̇."""
    model = mujoco.MjModel.from_xml_path(str(ds.path / "scene.xml"))
    data = mujoco.MjData(model)
    cone = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "cone")
    plane = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "contact_plane")
    tip = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "cone_tip_collision")
    jac = np.zeros((3, model.nv))
    fromto = np.zeros(6)

    def point_jacobian(q, local):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        world = data.xpos[cone] + data.xmat[cone].reshape(3, 3) @ local
        mujoco.mj_jac(model, data, jac, None, world, cone)
        return jac.copy()

    eps = 1e-6
    contact = np.flatnonzero(ds.arrays["phi"] > 0.5)
    for j in contact[:: max(1, len(contact) // n)][:n]:
        q, qd = ds.arrays["q_true"][j], ds.arrays["qd_true"][j]
        data.qpos[:], data.qvel[:], data.ctrl[:] = q, qd, ds.arrays["tau_true"][j]
        mujoco.mj_forward(model, data)
        if data.ncon:
            point = data.contact[0].pos.copy()
        else:  # within env.phi.tolerance: midway between the tip and the surface
            mujoco.mj_geomDistance(model, data, plane, tip, 0.01, fromto)
            point = 0.5 * (fromto[:3] + fromto[3:])
        local = data.xmat[cone].reshape(3, 3).T @ (point - data.xpos[cone])
        assert point_jacobian(q, local) == pytest.approx(ds.arrays["jc"][j], abs=1e-12)
        jdot = (point_jacobian(q + eps * qd, local) - point_jacobian(q - eps * qd, local)) / (2 * eps)
        assert jdot @ qd == pytest.approx(ds.arrays["jdot_qd"][j], abs=1e-7)


def start_energy_ratio(ds, first: int = 5) -> float:
    """Mean standardised target energy (sum of squared z-scores of qdd) of each trajectory's first
    ``first`` samples, over the dataset's mean: 1 when the start is like any other moment."""
    qdd, traj = ds.arrays["qdd"], ds.arrays["traj"]
    energy = (((qdd - qdd.mean(axis=0)) / qdd.std(axis=0)) ** 2).sum(axis=1)
    starts = np.zeros(len(traj), dtype=bool)
    for i in np.unique(traj):
        starts[np.flatnonzero(traj == i)[:first]] = True
    return float(energy[starts].mean() / energy.mean())
