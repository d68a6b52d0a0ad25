"""The rigid-body prior of the structured models: the robot's contact-free dynamics, optionally wrong.

``RigidBodyPrior`` evaluates MuJoCo's constraint-free forward dynamics of a scene's arm
(``pgnn.sim.rigid_body``: ``q̈ = M⁻¹ (τ + qfrc_passive − qfrc_bias)``) and the terms a
structured model builds on: ``M⁻¹`` and ``h = qfrc_passive − qfrc_bias``, so that
``q̈_prior = M⁻¹ (τ + h)``.

With ``error = ε > 0`` the prior is a *perturbed* copy of the robot (``model.prior.error``): every
body's mass, its rotational inertia and its centre of mass are changed by a seeded relative
error, so that a structured model is never scored on a perfect prior only:

- mass ``m ← m (1 + ε a)``;
- inertia ``I ← I (1 + ε b)`` (one factor per body for all three principal moments, so the
  inertia stays physical: positive and within the triangle inequality);
- centre of mass ``c ← c + ε |c| d``, with ``d`` uniform in the cube ``[-1, 1]³``;

``a``, ``b`` uniform in ``[-1, 1]``, drawn per body (the world body excluded) from
``numpy.random.default_rng([seed, PRIOR_STREAM])``. ``ε = 0`` is the scene's model exactly.
Kinematics (joint axes, link lengths), armature and damping are not perturbed: a robot's
kinematics are known far better than its inertial parameters.

States that are not finite (a diverging rollout's) give NaN rows, not an exception: the closed
loop records a blow-up there.
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np

from pgnn.sim.scene import Scene

PRIOR_STREAM = 7  # seeds the prior's perturbation apart from every other stream drawn from a seed
_FREE = mujoco.mjtDisableBit.mjDSBL_CONSTRAINT | mujoco.mjtDisableBit.mjDSBL_CONTACT
_PRIORS: dict[tuple[int, float, int], tuple[mujoco.MjModel, RigidBodyPrior]] = {}  # (id(model), ε, seed) -> prior


def perturbed_model(model: mujoco.MjModel, *, error: float, seed: int) -> mujoco.MjModel:
    """A copy of ``model`` with every body's mass, inertia and centre of mass perturbed (module docstring).

    Args:
        model: The scene's model (left unchanged).
        error: Relative error ε ≥ 0 (0: an exact copy).
        seed: Seeds the perturbation.

    Raises:
        ValueError: ``error`` is negative or not finite, or ≥ 1 (a mass could reach zero).
    """
    error = float(error)
    if not (np.isfinite(error) and 0.0 <= error < 1.0):
        raise ValueError(f"model.prior.error = {error}: must be in [0, 1)")
    out = copy.copy(model)  # an independent copy
    if error == 0.0:
        return out
    rng = np.random.default_rng([int(seed), PRIOR_STREAM])
    n = model.nbody - 1  # body 0 is the world
    mass_factor = 1.0 + error * rng.uniform(-1.0, 1.0, n)
    inertia_factor = 1.0 + error * rng.uniform(-1.0, 1.0, n)
    shift = error * rng.uniform(-1.0, 1.0, (n, 3))
    out.body_mass[1:] = model.body_mass[1:] * mass_factor
    out.body_inertia[1:] = model.body_inertia[1:] * inertia_factor[:, None]
    out.body_ipos[1:] = model.body_ipos[1:] + shift * np.linalg.norm(model.body_ipos[1:], axis=1, keepdims=True)
    return out


class RigidBodyPrior:
    """Contact-free forward dynamics of a scene's robot with prior error ε, on batches of states.

    Args:
        scene: The compiled scene (its plane does not matter: contact is off).
        error: Relative error ε of the inertial parameters (0: MuJoCo's model exactly).
        seed: Seeds the perturbation (``model.prior.seed``).
    """

    def __init__(self, scene: Scene, *, error: float = 0.0, seed: int = 0) -> None:
        self.error = float(error)
        self.seed = int(seed)
        self.model = perturbed_model(scene.model, error=self.error, seed=self.seed)
        self.model.opt.disableflags |= _FREE
        self.data = mujoco.MjData(self.model)  # one per prior: a fresh MjData costs milliseconds
        self.nv = self.model.nv

    def _states(self, **arrays: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """The arrays as float64 ``(B, nv)`` and which rows are finite throughout; ValueError on shapes."""
        out = {name: np.asarray(v, dtype=np.float64) for name, v in arrays.items()}
        lengths = {v.shape[0] if v.ndim == 2 else None for v in out.values()}
        if any(v.ndim != 2 or v.shape[1] != self.nv for v in out.values()) or len(lengths) != 1:
            shapes = {name: v.shape for name, v in out.items()}
            raise ValueError(f"{', '.join(out)} must all be (B, {self.nv}) arrays with the same B; got {shapes}")
        finite = np.logical_and.reduce([np.isfinite(v).all(axis=1) for v in out.values()])
        return out, finite

    def _at(self, q: np.ndarray, qd: np.ndarray) -> None:
        """Position and velocity stages at one state: M and its factorisation, qfrc_bias, qfrc_passive."""
        self.data.qpos[:] = q
        self.data.qvel[:] = qd
        mujoco.mj_fwdPosition(self.model, self.data)
        mujoco.mj_fwdVelocity(self.model, self.data)

    def qdd(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """(B, nv) ``M⁻¹ (τ + qfrc_passive − qfrc_bias)`` at (B, nv) q, q̇, τ; NaN rows where an input is not finite."""
        arrays, finite = self._states(q=q, qd=qd, tau=tau)
        out = np.full((len(finite), self.nv), np.nan)
        force = np.empty(self.nv)
        for b in np.flatnonzero(finite):
            self._at(arrays["q"][b], arrays["qd"][b])
            np.subtract(arrays["tau"][b] + self.data.qfrc_passive, self.data.qfrc_bias, out=force)
            mujoco.mj_solveM(self.model, self.data, out[b : b + 1], force[None])
        return out

    def terms(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``M⁻¹`` (B, nv, nv) and ``h = qfrc_passive − qfrc_bias`` (B, nv) at (B, nv) q, q̇; NaN where not finite."""
        arrays, finite = self._states(q=q, qd=qd)
        minv = np.full((len(finite), self.nv, self.nv), np.nan)
        h = np.full((len(finite), self.nv), np.nan)
        eye = np.eye(self.nv)
        for b in np.flatnonzero(finite):
            self._at(arrays["q"][b], arrays["qd"][b])
            mujoco.mj_solveM(self.model, self.data, minv[b], eye)  # M symmetric: rows of M⁻¹ = columns
            h[b] = self.data.qfrc_passive - self.data.qfrc_bias
        return minv, h


def rigid_body_prior(scene: Scene, *, error: float = 0.0, seed: int = 0) -> RigidBodyPrior:
    """The ``RigidBodyPrior`` of ``scene`` with error ε and seed, made once per (scene's model, ε, seed).

    Making one costs ~5 ms (a model copy with its meshes, an ``MjData``), so a prior evaluated at
    every step of a rollout, or per test environment, is made once.
    """
    key = (id(scene.model), float(error), int(seed))
    cached = _PRIORS.get(key)
    if cached is None or cached[0] is not scene.model:
        if len(_PRIORS) >= 16:
            _PRIORS.pop(next(iter(_PRIORS)))
        cached = _PRIORS[key] = (scene.model, RigidBodyPrior(scene, error=error, seed=seed))  # holds the id
    return cached[1]
