"""The robot without contact: MuJoCo's constraint-free forward dynamics of the scene's arm.

``q̈ = M(q)⁻¹ (τ + qfrc_passive(q̇) − qfrc_bias(q, q̇))``, with

- ``M``: the joint-space inertia, joint armature included (Menagerie's Panda: 0.1 kg m²);
- ``qfrc_bias``: gravity, Coriolis and centrifugal forces (MuJoCo's recursive Newton-Euler);
- ``qfrc_passive``: the joint damping (Menagerie's Panda: 1 N m s/rad on every joint; no springs,
  no gravity compensation). It belongs to "the robot without contact": the recorded label
  includes it, and leaving it out costs up to ``D q̇`` N m of torque, far above round-off;
- ``τ``: the joint torque, applied directly (the scene's actuators are gear-1 torque motors, so
  ``qfrc_actuator = τ``; no clipping to the torque limits, so a measured torque is used as is).

Every constraint (the tip-plane contact, joint limits) is disabled, so this is exactly the
recorded label ``qacc`` wherever no constraint acts, i.e. in free motion, and differs from it by
the contact force's effect ``M⁻¹ J_cᵀ f_c`` in contact.
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np
from omegaconf import DictConfig

from pgnn.sim.scene import Scene, build_scene

_CONTACT_FREE: dict[int, tuple[mujoco.MjModel, mujoco.MjModel]] = {}  # id(model) -> (model, its copy)


def _contact_free(model: mujoco.MjModel) -> mujoco.MjModel:
    """A copy of ``model`` with constraints and contact off, made once per model (a copy costs ~4 ms:
    the meshes), so rolling a rigid-body model out step by step does not copy it at every step."""
    cached = _CONTACT_FREE.get(id(model))
    if cached is None or cached[0] is not model:
        free = copy.copy(model)  # an independent copy: the scene's own model keeps its constraints
        free.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT | mujoco.mjtDisableBit.mjDSBL_CONTACT
        if len(_CONTACT_FREE) >= 8:
            _CONTACT_FREE.pop(next(iter(_CONTACT_FREE)))
        cached = _CONTACT_FREE[id(model)] = (model, free)  # holding model keeps its id from being reused
    return cached[1]


def rigid_body_qdd(scene_or_env: Scene | DictConfig, *, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Contact-free forward dynamics of the scene's robot at a batch of states and torques.

    Args:
        scene_or_env: A compiled ``Scene``, or an ``env`` config node to build one from
            (``build_scene``; the plane does not matter, contact is off).
        q: (B, 7) joint positions, rad.
        qd: (B, 7) joint velocities, rad/s.
        tau: (B, 7) joint torques, N m.

    Returns:
        (B, 7) joint accelerations, rad/s², float64.

    Raises:
        ValueError: the arrays are not (B, nv) with one common B, or are not finite.
    """
    scene = scene_or_env if isinstance(scene_or_env, Scene) else build_scene(scene_or_env)
    model = _contact_free(scene.model)
    nv = model.nv
    arrays = {name: np.asarray(v, dtype=np.float64) for name, v in (("q", q), ("qd", qd), ("tau", tau))}
    lengths = {name: v.shape[0] if v.ndim == 2 else None for name, v in arrays.items()}
    if any(v.ndim != 2 or v.shape[1] != nv for v in arrays.values()) or len(set(lengths.values())) != 1:
        shapes = {name: v.shape for name, v in arrays.items()}
        raise ValueError(f"q, qd, tau must all be (B, {nv}) arrays with the same B; got {shapes}")
    for name, v in arrays.items():
        if not np.isfinite(v).all():
            raise ValueError(f"{name} has {int((~np.isfinite(v)).sum())} non-finite entries")
    data = mujoco.MjData(model)
    force = np.empty(nv)
    out = np.empty((arrays["q"].shape[0], nv))
    for b in range(out.shape[0]):
        data.qpos[:] = arrays["q"][b]
        data.qvel[:] = arrays["qd"][b]
        # Position and velocity stages: M and its factorisation, qfrc_bias, qfrc_passive (ctrl unused).
        mujoco.mj_fwdPosition(model, data)
        mujoco.mj_fwdVelocity(model, data)
        np.subtract(arrays["tau"][b] + data.qfrc_passive, data.qfrc_bias, out=force)
        mujoco.mj_solveM(model, data, out[b : b + 1], force[None])
    return out
