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
the contact force's effect ``M⁻¹ J_cᵀ f_c`` in contact. ``pgnn.sim.prior`` evaluates it (and the
perturbed priors of ``model.prior.error``).
"""

from __future__ import annotations

import numpy as np
from omegaconf import DictConfig

from pgnn.sim.prior import rigid_body_prior
from pgnn.sim.scene import Scene, build_scene


def rigid_body_qdd(scene_or_env: Scene | DictConfig, *, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Contact-free forward dynamics of the scene's robot at a batch of states and torques.

    Args:
        scene_or_env: A compiled ``Scene``, or an ``env`` config node to build one from
            (``build_scene``; the plane does not matter, contact is off).
        q: (B, 7) joint positions, rad.
        qd: (B, 7) joint velocities, rad/s.
        tau: (B, 7) joint torques, N m.

    Returns:
        (B, 7) joint accelerations, rad/s², float64; NaN in the rows where an input is not finite
        (a diverging rollout's state, or the torque its controller computed there).

    Raises:
        ValueError: the arrays are not (B, nv) with one common B.
    """
    scene = scene_or_env if isinstance(scene_or_env, Scene) else build_scene(scene_or_env)
    return rigid_body_prior(scene).qdd(q, qd, tau)
