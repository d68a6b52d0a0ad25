"""The rigid-body prior (pgnn.sim.prior): exact at ε = 0, a seeded physical perturbation otherwise, NaN for
non-finite states; checked against MuJoCo's own forward dynamics and numpy."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from helpers.configs import compose_generate

from pgnn.sim import build_scene, rigid_body_qdd
from pgnn.sim.prior import RigidBodyPrior, perturbed_model


@pytest.fixture(scope="module")
def scene():
    return build_scene(compose_generate("env=flat_horizontal").env)


def _states(scene, n: int = 6, seed: int = 0):
    rng = np.random.default_rng(seed)
    q = scene.home_qpos + rng.uniform(-0.3, 0.3, (n, scene.model.nv))
    return q, rng.uniform(-1, 1, q.shape), rng.uniform(-5, 5, q.shape)


def _mujoco_unconstrained(model, q, qd, tau):
    """qacc_smooth of mj_forward: MuJoCo's acceleration before any constraint, motors driven by tau."""
    data = mujoco.MjData(model)
    out = np.empty_like(q)
    for b in range(len(q)):
        data.qpos[:], data.qvel[:], data.ctrl[:] = q[b], qd[b], tau[b]
        mujoco.mj_forward(model, data)
        out[b] = data.qacc_smooth
    return out


def test_an_exact_prior_is_mujocos_model_exactly(scene):
    q, qd, tau = _states(scene)
    prior = RigidBodyPrior(scene, error=0.0, seed=123)
    np.testing.assert_allclose(
        prior.qdd(q, qd, tau), _mujoco_unconstrained(scene.model, q, qd, tau), rtol=1e-9, atol=1e-9
    )
    copy = perturbed_model(scene.model, error=0.0, seed=5)
    for field in ("body_mass", "body_inertia", "body_ipos"):
        assert np.array_equal(getattr(copy, field), getattr(scene.model, field))


def test_the_terms_give_the_prior_and_m_inverse(scene):
    q, qd, tau = _states(scene)
    prior = RigidBodyPrior(scene, error=0.2, seed=1)
    minv, h = prior.terms(q, qd)
    np.testing.assert_allclose(np.einsum("bij,bj->bi", minv, tau + h), prior.qdd(q, qd, tau), rtol=1e-9, atol=1e-9)
    data = mujoco.MjData(prior.model)
    mass = np.empty((scene.model.nv, scene.model.nv))
    data.qpos[:] = q[0]
    mujoco.mj_forward(prior.model, data)
    mujoco.mj_fullM(prior.model, data, mass)
    np.testing.assert_allclose(minv[0], np.linalg.inv(mass), rtol=1e-8, atol=1e-10)


def test_a_perturbed_prior_is_deterministic_by_seed_bounded_and_physical(scene):
    model, eps = scene.model, 0.1
    a, b, c = (perturbed_model(model, error=eps, seed=s) for s in (3, 3, 4))
    assert np.array_equal(a.body_mass, b.body_mass) and np.array_equal(a.body_ipos, b.body_ipos)
    assert not np.array_equal(a.body_mass, c.body_mass)
    ratio = a.body_mass[1:] / np.where(model.body_mass[1:] > 0, model.body_mass[1:], 1)
    assert np.all(np.abs(ratio[model.body_mass[1:] > 0] - 1) <= eps) and np.any(np.abs(ratio - 1) > eps / 10)
    moments = a.body_inertia[1:]
    assert np.all(moments >= 0)
    s = moments.sum(1, keepdims=True)
    assert np.all(s - moments >= moments - 1e-12)  # triangle inequality: I_i <= I_j + I_k
    shift = np.linalg.norm(a.body_ipos[1:] - model.body_ipos[1:], axis=1)
    assert np.all(shift <= eps * np.sqrt(3) * np.linalg.norm(model.body_ipos[1:], axis=1) + 1e-15)
    q, qd, tau = _states(scene)
    exact = RigidBodyPrior(scene).qdd(q, qd, tau)
    wrong = RigidBodyPrior(scene, error=eps, seed=3).qdd(q, qd, tau)
    relative = np.linalg.norm(wrong - exact) / np.linalg.norm(exact)
    assert 1e-3 < relative < 1.0  # a 10 % inertial error changes q̈ by per cents, not by nothing or everything
    assert model.body_mass[1] == perturbed_model(model, error=0.0, seed=0).body_mass[1]  # the scene is unchanged


def test_non_finite_states_give_nan_rows_not_an_exception(scene):
    q, qd, tau = _states(scene, n=4)
    tau[1, 2] = np.nan
    qd[3, 0] = np.inf
    qdd = rigid_body_qdd(scene, q=q, qd=qd, tau=tau)
    assert np.isnan(qdd[[1, 3]]).all() and np.isfinite(qdd[[0, 2]]).all()
    np.testing.assert_allclose(
        qdd[[0, 2]], _mujoco_unconstrained(scene.model, q[[0, 2]], qd[[0, 2]], tau[[0, 2]]), rtol=1e-9, atol=1e-9
    )
    with pytest.raises(ValueError, match="same B"):
        rigid_body_qdd(scene, q=q, qd=qd[:2], tau=tau)


@pytest.mark.parametrize("error", [-0.1, 1.0, float("nan")])
def test_an_impossible_error_is_refused(scene, error):
    with pytest.raises(ValueError, match=r"model\.prior\.error"):
        perturbed_model(scene.model, error=error, seed=0)
