"""Joint-space computed-torque control.

tau = M(q) (qdd_d + Kp (q_d - q) + Kd (qd_d - qd)) + h(q, qd), where h is MuJoCo's bias
force (Coriolis, centrifugal, gravity) minus its passive force (the joints' viscous
damping), both evaluated at the current state. The command is clipped to the motor
limits; what is returned is the torque actually applied.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np


@dataclasses.dataclass(frozen=True)
class ComputedTorque:
    """Gains (1/s^2 and 1/s, the paper's Kp = 180, Kd = 120) and the per-joint torque limits (N m)."""

    kp: float
    kd: float
    torque_limits: np.ndarray

    @classmethod
    def from_config(cls, controller_cfg, *, torque_limits: np.ndarray) -> ComputedTorque:
        """The controller of ``env.controller`` (``kp``, ``kd``) for a scene's ``torque_limits``."""
        return cls(kp=float(controller_cfg.kp), kd=float(controller_cfg.kd), torque_limits=torque_limits)

    def __call__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        q_d: np.ndarray,
        qd_d: np.ndarray,
        qdd_d: np.ndarray,
    ) -> tuple[np.ndarray, bool]:
        """Torque for the current state of ``data``.

        ``data`` must hold position- and velocity-dependent quantities for the current
        state (after ``mj_step1`` or ``mj_forward``).

        Returns:
            tau: (nv,) applied torque, N m, and whether any joint was clipped.
        """
        acceleration = qdd_d + self.kp * (q_d - data.qpos) + self.kd * (qd_d - data.qvel)
        tau = np.empty(model.nv)
        mujoco.mj_mulM(model, data, tau, acceleration)
        tau += data.qfrc_bias - data.qfrc_passive
        clipped = np.clip(tau, -self.torque_limits, self.torque_limits)
        return clipped, bool(np.any(clipped != tau))
