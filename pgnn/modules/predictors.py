"""Every model as a ``pgnn.sim.harness.Predict``: what the closed loop and the control metrics call.

A ``Predict`` takes numpy float64 states, torques and the contact geometry at those states and
returns q̈ in rad/s². A network computes in its own precision (float32 by default); a model with
the rigid-body prior in it (``model=residual``, ``model=contact_force``) evaluates its prior at
the given states in the run's scene (``pgnn.sim.prior``), so the caller only passes the scene.
"""

from __future__ import annotations

import mujoco
import numpy as np
import torch

from pgnn.modules.baselines import baseline_predictor
from pgnn.modules.dynamics_module import DynamicsModule
from pgnn.sim import Scene
from pgnn.sim.harness import Predict
from pgnn.sim.prior import RigidBodyPrior, rigid_body_prior


def network_predictor(network: DynamicsModule, scene: Scene) -> Predict:
    """``DynamicsModule.predict`` on numpy float64 arrays, in ``scene`` (the env the model is used in).

    The contact geometry goes to the models that read it (projected and structured ones); a
    structured model's prior is evaluated at the given states in ``scene`` (``rigid_body_prior``,
    with the model's ``prior``): NaN rows where a state is not finite. A model with a wall
    (``model.prior.wall_hz``) also gets the tip's distance to ``scene``'s plane at each state.
    """
    walled = (network.prior or {}).get("wall_hz") is not None
    contact_inputs = network.projection is not None or walled
    prior = None
    if network.structure is not None:
        prior = rigid_body_prior(scene, error=network.prior["error"], seed=network.prior["seed"])
    kinematics = mujoco.MjData(scene.model) if walled else None

    def predict(
        q: np.ndarray,
        qd: np.ndarray,
        tau: np.ndarray,
        u: np.ndarray,
        phi: np.ndarray,
        *,
        jc: np.ndarray,
        minv_a: np.ndarray,
        jdot_qd: np.ndarray,
    ) -> np.ndarray:
        inputs = [_tensor(a) for a in (q, qd, tau, u, phi)]
        contact = {"jc": _tensor(jc), "minv_a": _tensor(minv_a), "jdot_qd": _tensor(jdot_qd)} if contact_inputs else {}
        if walled:
            contact["tip_dist"] = torch.from_numpy(tip_distances(scene, kinematics, q))
        if prior is not None:
            prior_qdd, minv_jct = prior_inputs(prior, q, qd, tau, jc)
            contact.update(prior_qdd=_tensor(prior_qdd), minv_jct=_tensor(minv_jct))
        return network.predict(*inputs, **contact).double().numpy()

    return predict


def prior_inputs(
    prior: RigidBodyPrior, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, jc: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """What a structured model reads of its prior at (B, nv) states and torques: (B, nv) q̈_prior =
    M⁻¹(τ + h) and (B, nv, 3) M⁻¹J_cᵀ of the (B, 3, nv) contact Jacobians, float64 (NaN rows where not finite)."""
    minv, h = prior.terms(q, qd)
    return np.einsum("bij,bj->bi", minv, tau + h), np.matmul(minv, np.swapaxes(jc, 1, 2))


def tip_distances(scene: Scene, data: mujoco.MjData, q: np.ndarray) -> np.ndarray:
    """(B,) float64 signed distance of the cone's tip to the plane at each (B, nv) q, m (NaN where q is not
    finite), as the dataset records ``tip_dist``; ``data`` is scratch of ``scene.model``."""
    tips = np.full((len(q), 3), np.nan)
    for b in np.flatnonzero(np.isfinite(q).all(axis=1)):
        data.qpos[:] = q[b]
        mujoco.mj_kinematics(scene.model, data)
        tips[b] = data.site_xpos[scene.tip_site]
    return scene.plane.signed_distance(tips)  # one product for all rows, as the dataset's (pgnn.sim.rollout)


def _tensor(a: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))


def baseline_predict(name: str, datamodule, *, env: str, prior: dict | None = None) -> Predict:
    """``baseline_predictor`` as a ``Predict`` (``prior``: rigid_body's ``model.prior``); a baseline reads none
    of the contact geometry."""
    baseline = baseline_predictor(name, datamodule, env=env, prior=prior)

    def predict(
        q: np.ndarray, qd: np.ndarray, tau: np.ndarray, u: np.ndarray, phi: np.ndarray, **contact: np.ndarray
    ) -> np.ndarray:
        return baseline(q, qd, tau, u, phi)

    return predict
