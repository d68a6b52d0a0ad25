"""Control authority: how a model's q̈ answers torque and states off the recorded path, against MuJoCo there.

Two questions a controller asks of a forward-dynamics model, answered at test states against
MuJoCo's own forward dynamics (contact included) at the same state:

- ``tau_jacobian_error``: ‖∂q̈̂/∂τ − ∂q̈/∂τ‖_F / ‖∂q̈/∂τ‖_F per state, both Jacobians by central
  differences with the step ``TAU_STEP`` on each joint's torque. MuJoCo's side: ``mj_forward``
  with ``ctrl = τ ± h e_j`` on a copy of the scene's model with warm start disabled (qacc then
  depends on the state and ctrl only, so the differences are deterministic) and the actuators'
  ctrl and force limits off (a recorded torque at its limit would otherwise be clipped on one
  side only). The model's side: its ``Predict`` at the same (q, q̇) and the recorded contact
  inputs of the state.
- off the path: each state moved by seeded Gaussian δq (``SIGMA_Q`` per joint) and δq̇
  (``SIGMA_QD``), with the component along the contact normal removed where the recorded state is
  in contact (``tangential_perturbations``), τ as recorded; the contact inputs recomputed at the
  moved state with the closed-loop harness's code (``record_contact`` after ``mj_fwdPosition``,
  ``mj_fwdVelocity``, ``env.phi.tolerance``); labelled by ``mj_forward``'s ``qacc`` there.

The states are a fixed subsample of each environment's test rows (``spread_rows``): MuJoCo's
side is computed once per environment (``Authority``) and shared by every model scored on it.
docs/training.md "Control metrics" gives the sizes, steps and costs. Units: m, s, rad, N m.
"""

from __future__ import annotations

import copy
import zlib

import mujoco
import numpy as np

from pgnn.sim.contact import ContactScratch, contact_buffers, record_contact
from pgnn.sim.harness import Predict, mujoco_qacc
from pgnn.sim.scene import Scene

TAU_STEP = 1e-2  # N m: central-difference step on each joint torque (both Jacobians; see docs/training.md)
STATES_PER_ENV = 256  # test states per environment at which both metrics are computed
SIGMA_Q = 1e-3  # rad: std of the off-path joint-position perturbation
SIGMA_QD = 1e-2  # rad/s: std of the off-path joint-velocity perturbation
OFF_PATH_SEED = 24  # with the environment's name, seeds the perturbations
CONTACT_KEYS = ("u", "phi", "jc", "minv_a", "jdot_qd")  # the contact inputs of a Predict, in its order


def spread_rows(n_rows: int, count: int = STATES_PER_ENV) -> np.ndarray:
    """``count`` row indices spread evenly over ``n_rows`` (all rows when there are fewer), ascending."""
    if n_rows <= count:
        return np.arange(n_rows)
    return np.unique(np.linspace(0, n_rows - 1, count).round().astype(int))


def authority_model(scene: Scene) -> mujoco.MjModel:
    """A copy of the scene's model whose ``mj_forward`` qacc is a function of (q, q̇, ctrl) alone, ctrl unclipped."""
    model = copy.copy(scene.model)
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_WARMSTART
    model.actuator_ctrllimited[:] = 0
    model.actuator_forcelimited[:] = 0
    return model


def forward_qacc(model: mujoco.MjModel, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """``qacc`` of ``mj_forward`` at each (q, q̇, ctrl = τ): (B, nv) each -> (B, nv) rad/s²."""
    return mujoco_qacc(model, mujoco.MjData(model), q, qd, tau)


def _torque_steps(tau: np.ndarray, step: float) -> np.ndarray:
    """(B, 2 nv, nv): τ + h e_j for every j, then τ − h e_j for every j."""
    nv = tau.shape[1]
    shift = step * np.concatenate([np.eye(nv), -np.eye(nv)])
    return tau[:, None, :] + shift[None]


def _central_difference(qdd: np.ndarray, step: float) -> np.ndarray:
    """(B, 2 nv, nv) answers to ``_torque_steps`` -> (B, nv, nv) Jacobians, [b, i, j] = ∂q̈_i/∂τ_j."""
    nv = qdd.shape[2]
    return np.swapaxes(qdd[:, :nv] - qdd[:, nv:], 1, 2) / (2.0 * step)


def mujoco_tau_jacobian(
    model: mujoco.MjModel, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, *, step: float = TAU_STEP
):
    """MuJoCo's ∂q̈/∂τ at each state by central differences on ``model`` (``authority_model``): (B, nv, nv)."""
    taus = _torque_steps(tau, step)
    reps = taus.shape[1]
    qdd = forward_qacc(model, np.repeat(q, reps, 0), np.repeat(qd, reps, 0), taus.reshape(-1, tau.shape[1]))
    return _central_difference(qdd.reshape(taus.shape), step)


def predict_tau_jacobian(
    predict: Predict, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, contact: dict, *, step: float = TAU_STEP
) -> np.ndarray:
    """A model's ∂q̈̂/∂τ at each state by central differences, with the state's contact inputs: (B, nv, nv)."""
    taus = _torque_steps(tau, step)
    reps = taus.shape[1]
    rep = {k: np.repeat(np.asarray(contact[k], dtype=float), reps, 0) for k in CONTACT_KEYS}
    qdd = predict(
        np.repeat(q, reps, 0),
        np.repeat(qd, reps, 0),
        taus.reshape(-1, tau.shape[1]),
        rep["u"],
        rep["phi"],
        jc=rep["jc"],
        minv_a=rep["minv_a"],
        jdot_qd=rep["jdot_qd"],
    )
    return _central_difference(np.asarray(qdd, dtype=float).reshape(taus.shape), step)


def relative_jacobian_error(estimate: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """‖estimate − truth‖_F / ‖truth‖_F per state: (B, n, n) each -> (B,); inf where a model is not finite."""
    with np.errstate(invalid="ignore", over="ignore"):
        error = np.linalg.norm(estimate - truth, axis=(1, 2)) / np.linalg.norm(truth, axis=(1, 2))
    return np.where(np.isfinite(error), error, np.inf)


def contact_features(scene: Scene, env_cfg, q: np.ndarray, qd: np.ndarray) -> dict[str, np.ndarray]:
    """The contact inputs at each state as the closed-loop harness computes them (``contact_buffers`` keys)."""
    model = scene.model
    data = mujoco.MjData(model)
    scratch = ContactScratch(model)
    features = contact_buffers(len(q), model.nv)
    for b in range(len(q)):
        data.qpos[:], data.qvel[:] = q[b], qd[b]
        mujoco.mj_fwdPosition(model, data)  # as the harness's _kinematics: what mj_step1 leaves
        mujoco.mj_fwdVelocity(model, data)
        record_contact(scene, data, features, b, scratch, float(env_cfg.phi.tolerance))
    return features


def tip_jacobians(scene: Scene, q: np.ndarray) -> np.ndarray:
    """The translational Jacobian of the cone's tip (site ``cone_tip``) at each q: (B, nv) -> (B, 3, nv), m/rad."""
    model = scene.model
    data = mujoco.MjData(model)
    out = np.zeros((len(q), 3, model.nv))
    for b in range(len(q)):
        data.qpos[:] = q[b]
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_jacSite(model, data, out[b], None, scene.tip_site)
    return out


def tangential_perturbations(
    rng: np.random.Generator, *, phi: np.ndarray, u: np.ndarray, jc: np.ndarray, sigma: float
) -> np.ndarray:
    """Gaussian joint-space steps of std ``sigma``; where phi = 1, minus their part along a = J_cᵀu.

    Removing the component along a (the joint-space direction that moves the contact point along
    the normal) keeps a state in contact at its depth to first order, so the moved state does not
    press into the plane by more than the data ever show.
    """
    delta = rng.normal(scale=sigma, size=(len(phi), jc.shape[2]))
    a = np.einsum("bij,bi->bj", jc, u)
    norm2 = (a * a).sum(1)
    along = np.where((phi > 0.5) & (norm2 > 0), (a * delta).sum(1) / np.where(norm2 > 0, norm2, 1.0), 0.0)
    return delta - along[:, None] * a


class Authority:
    """MuJoCo's side of both metrics at one environment's test subsample, computed once, scored for any model.

    Args:
        scene: the environment's scene; ``env_cfg`` its config (``phi.tolerance``), ``env_name`` seeds the steps.
        q, qd, tau: (N, nv) the environment's test rows, physical units.
        contact: the rows' recorded contact inputs (``CONTACT_KEYS``), (N, ...).
        count: states in the subsample (``spread_rows``).
    """

    def __init__(self, scene: Scene, env_cfg, env_name: str, *, q, qd, tau, contact: dict, count=STATES_PER_ENV):
        self.scene = scene
        self.rows = spread_rows(len(q), count)
        model = authority_model(scene)
        q, qd, tau = (np.asarray(a, dtype=float)[self.rows] for a in (q, qd, tau))
        self.state = {"q": q, "qd": qd, "tau": tau}
        self.contact = {k: np.asarray(contact[k], dtype=float)[self.rows] for k in CONTACT_KEYS}
        self.truth = mujoco_tau_jacobian(model, q, qd, tau)
        rng = np.random.default_rng([OFF_PATH_SEED, zlib.crc32(env_name.encode())])
        c = self.contact
        steps = {
            key: tangential_perturbations(rng, phi=c["phi"], u=c["u"], jc=c["jc"], sigma=sigma)
            for key, sigma in (("q", SIGMA_Q), ("qd", SIGMA_QD))
        }
        self.moved = {"q": q + steps["q"], "qd": qd + steps["qd"], "tau": tau}
        self.moved_contact = contact_features(scene, env_cfg, self.moved["q"], self.moved["qd"])
        self.moved_qacc = forward_qacc(model, self.moved["q"], self.moved["qd"], tau)

    def jacobian_errors(self, predict: Predict) -> np.ndarray:
        """(S,) ``relative_jacobian_error`` of the model at the subsample."""
        estimate = predict_tau_jacobian(predict, self.state["q"], self.state["qd"], self.state["tau"], self.contact)
        return relative_jacobian_error(estimate, self.truth)

    def off_path_prediction(self, predict: Predict) -> np.ndarray:
        """(S, nv) the model's q̈ at the moved states (labels: ``moved_qacc``)."""
        c = self.moved_contact
        m = self.moved
        qdd = predict(m["q"], m["qd"], m["tau"], c["u"], c["phi"], jc=c["jc"], minv_a=c["minv_a"], jdot_qd=c["jdot_qd"])
        return np.asarray(qdd, dtype=float)
