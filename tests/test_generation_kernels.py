"""The generation loop's per-step arithmetic (issue 25): the in-place computed-torque law, the in-place
dither, and IK's written-out vector helpers, each against an independent computation.

The controller is checked against the law written here with MuJoCo's dense mass matrix (``mj_fullM``)
and its bias and passive forces, at states where the torque is clipped and where it is not; the
helpers against numpy's own ``clip``, ``cross`` and ``linalg.norm``. That the data stay byte-identical
is guarded in tests/test_excitation.py (the arrays' digest computed in a tree before these changes);
that a trajectory simulated in lockstep with others is bit for bit the trajectory alone, dither and
measurement noise included, here.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from helpers.configs import compose_generate

from pgnn.sim import SAMPLE_FIELDS, build_scene, plan_joint_path, rollout, rollouts, sample_circles
from pgnn.sim.controller import ComputedTorque
from pgnn.sim.excitation import apply_into
from pgnn.sim.ik import _cross, _norm

LIMITS = np.array([87, 87, 87, 87, 12, 12, 12], dtype=float)  # N m, the Panda datasheet (conf/env/scene)
KP, KD = 180.0, 120.0  # the paper's gains (conf/env/scene/panda_cone.yaml)


@pytest.fixture(scope="module")
def scene():
    return build_scene(compose_generate("env=flat_horizontal", "env.n_trajectories=1").env)


def _law(model, data, q_d, qd_d, qdd_d):
    """tau = M (qdd_d + Kp (q_d - q) + Kd (qd_d - qd)) + bias - passive, clipped; with M from mj_fullM."""
    mass = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, mass)
    wanted = mass @ (qdd_d + KP * (q_d - data.qpos) + KD * (qd_d - data.qvel)) + data.qfrc_bias - data.qfrc_passive
    return np.clip(wanted, -LIMITS, LIMITS), bool(np.any(np.abs(wanted) > LIMITS))


@pytest.mark.parametrize("spread", [0.02, 0.6], ids=["within-limits", "clipped"])
def test_controller_torque_is_the_computed_torque_law_from_the_dense_mass_matrix(scene, spread):
    model = scene.model
    controller = ComputedTorque.from_config(compose_generate().env.controller, torque_limits=scene.torque_limits)
    np.testing.assert_array_equal(controller.torque_limits, LIMITS)
    rng = np.random.default_rng(0)
    data = mujoco.MjData(model)
    into = np.full(model.nv, np.nan)
    clipped_states = 0
    for _ in range(40):
        data.qpos[:] = scene.home_qpos + rng.normal(0.0, spread, model.nq)
        data.qvel[:] = rng.normal(0.0, spread, model.nv)
        mujoco.mj_step1(model, data)  # what the generation loop calls before the controller
        q_d = data.qpos + rng.normal(0.0, spread, model.nq)
        qd_d, qdd_d = rng.normal(0.0, spread, model.nv), rng.normal(0.0, 10 * spread, model.nv)
        expected, expected_clipped = _law(model, data, q_d, qd_d, qdd_d)
        tau, clipped = controller(model, data, q_d, qd_d, qdd_d)
        np.testing.assert_allclose(tau, expected, rtol=0, atol=1e-12)
        assert clipped == expected_clipped
        assert controller.torque_into(into, model, data, q_d, qd_d, qdd_d) == expected_clipped
        np.testing.assert_allclose(into, expected, rtol=0, atol=1e-12)
        clipped_states += expected_clipped
    assert (clipped_states == 0) if spread < 0.1 else (clipped_states > 20)  # both branches are exercised


def test_controller_rows_are_each_rows_law_bit_for_bit(scene):
    """``torques_into`` (the closed loop's rows) gives every row what the law of that row alone gives."""
    model = scene.model
    controller = ComputedTorque(kp=KP, kd=KD, torque_limits=LIMITS)
    rng = np.random.default_rng(3)
    for rows in (1, 5, 2):  # a new row count after another: each has its own scratch
        datas = [mujoco.MjData(model) for _ in range(rows)]
        spread = np.where(np.arange(rows) % 2, 0.6, 0.02)[:, None]  # clipped and within-limits rows side by side
        for i, data in enumerate(datas):
            data.qpos[:] = scene.home_qpos + rng.normal(0.0, spread[i], model.nq)
            data.qvel[:] = rng.normal(0.0, spread[i], model.nv)
            mujoco.mj_fwdPosition(model, data)  # what the closed loop computes before the controller
            mujoco.mj_fwdVelocity(model, data)
        q_d = np.stack([d.qpos for d in datas]) + rng.normal(0.0, 1.0, (rows, model.nq)) * spread
        qd_d = rng.normal(0.0, 1.0, (rows, model.nv)) * spread
        qdd_d = rng.normal(0.0, 10.0, (rows, model.nv)) * spread
        q, qd = np.stack([d.qpos for d in datas]), np.stack([d.qvel for d in datas])
        out = np.full((rows, model.nv), np.nan)
        clipped = controller.torques_into(out, model, datas, q, qd, q_d, qd_d, qdd_d).any(axis=1)
        for r, data in enumerate(datas):
            expected, expected_clipped = _law(model, data, q_d[r], qd_d[r], qdd_d[r])
            np.testing.assert_allclose(out[r], expected, rtol=0, atol=1e-12)
            assert clipped[r] == expected_clipped
            alone = np.empty(model.nv)
            assert controller.torque_into(alone, model, data, q_d[r], qd_d[r], qdd_d[r]) == expected_clipped
            assert alone.tobytes() == out[r].tobytes()
        if rows > 1:
            assert clipped.any() and not clipped.all()


def test_controller_returns_a_new_array_at_every_call(scene):
    controller = ComputedTorque(kp=KP, kd=KD, torque_limits=LIMITS)
    data = mujoco.MjData(scene.model)
    data.qpos[:] = scene.home_qpos
    mujoco.mj_forward(scene.model, data)
    first, _ = controller(scene.model, data, scene.home_qpos, np.zeros(7), np.zeros(7))
    second, _ = controller(scene.model, data, scene.home_qpos + 0.1, np.zeros(7), np.zeros(7))
    assert first is not second and not np.shares_memory(first, second)
    assert not np.array_equal(first, second)


def test_dither_in_place_is_numpys_clip_of_the_sum():
    rng = np.random.default_rng(1)
    scratch = (np.empty(7), np.empty(7, dtype=bool))
    for _ in range(200):
        tau = rng.uniform(-1.0, 1.0, 7) * LIMITS
        dither = rng.normal(0.0, 5.0, 7)
        wanted = tau + dither
        expected = np.clip(wanted, -LIMITS, LIMITS)
        clipped = apply_into(tau, dither, -LIMITS, LIMITS, scratch)
        assert tau.tobytes() == expected.tobytes()  # clip and one addition: exact, so bit for bit
        assert clipped == bool(np.any(expected != wanted))


def test_ik_cross_and_norm_are_numpys_bit_for_bit():
    rng = np.random.default_rng(2)
    for _ in range(500):
        a, b = rng.normal(size=3), rng.normal(size=3) * 10.0 ** rng.integers(-6, 3)
        assert np.array(_cross(a, b)).tobytes() == np.cross(a, b).tobytes()
        x = rng.normal(size=7) * 10.0 ** rng.integers(-8, 2)
        assert _norm(x) == float(np.linalg.norm(x))


@pytest.mark.parametrize("regime", ["friction", "noisy"])
def test_trajectories_simulated_in_lockstep_are_each_bit_for_bit_as_alone(regime):
    env_cfg = compose_generate(
        "env=flat_horizontal", "env.n_trajectories=3", "env.period_s=1", f"regime={regime}", "excitation=dither"
    ).env
    scene = build_scene(env_cfg)
    circles = sample_circles(env_cfg.circle, plane=scene.plane, n_trajectories=3, seed=int(env_cfg.seed))
    plans = [plan_joint_path(scene, circle, env_cfg) for circle in circles]
    together = rollouts(scene, circles, env_cfg, plans=plans)
    for circle, (q_way, q_start), (arrays, stats) in zip(circles, plans, together, strict=True):
        alone, alone_stats = rollout(scene, circle, env_cfg, q_waypoints=q_way, q_start=q_start)
        for key in SAMPLE_FIELDS:
            assert arrays[key].tobytes() == alone[key].tobytes(), key
        assert stats == alone_stats
        assert (arrays["traj"] == circle.index).all() and stats["dither_rms"]
    assert len({arrays["q_true"].tobytes() for arrays, _ in together}) == 3  # three different trajectories
