"""Joint-space computed-torque control.

tau = M(q) (qdd_d + Kp (q_d - q) + Kd (qd_d - qd)) + h(q, qd), where h is MuJoCo's bias
force (Coriolis, centrifugal, gravity) minus its passive force (the joints' viscous
damping), both evaluated at the current state. The command is clipped to the motor
limits; what is returned is the torque actually applied.

The law runs at every simulation step, so it is written as ufuncs into preallocated buffers
(``torque_into``): the same floating-point operations, in the same order, as the expression
above, without allocating seven-element arrays at 1 kHz (about 3x less Python time per step).
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np


@dataclasses.dataclass(frozen=True)
class ComputedTorque:
    """Gains (1/s^2 and 1/s, the paper's Kp = 180, Kd = 120) and the per-joint torque limits (N m).

    The instance holds scratch buffers: one controller serves one loop at a time (not thread-safe).
    """

    kp: float
    kd: float
    torque_limits: np.ndarray
    _buffers: dict = dataclasses.field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        limits = np.asarray(self.torque_limits, dtype=float)
        nv = len(limits)
        buffers = {"lower": -limits, "upper": limits.copy(), "mask": np.empty(nv, dtype=bool)}
        buffers.update({name: np.empty(nv) for name in ("acceleration", "term", "command")})
        object.__setattr__(self, "_buffers", buffers)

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
            tau: (nv,) applied torque, N m (a new array), and whether any joint was clipped.
        """
        tau = np.empty(model.nv)
        clipped = self.torque_into(tau, model, data, q_d, qd_d, qdd_d)
        return tau, clipped

    def torque_into(
        self,
        out: np.ndarray,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        q_d: np.ndarray,
        qd_d: np.ndarray,
        qdd_d: np.ndarray,
    ) -> bool:
        """Write the applied torque into ``out`` ((nv,) float64); return whether any joint was clipped.

        Bit for bit the law of the module docstring as numpy evaluates it left to right:
        ``qdd_d + kp * (q_d - q) + kd * (qd_d - qd)``, then ``M @ that + (bias - passive)``,
        then ``clip(tau, -limits, limits)`` (as ``minimum(maximum(tau, -limits), limits)``).
        """
        b = self._buffers
        acceleration, term, command = b["acceleration"], b["term"], b["command"]
        np.subtract(q_d, data.qpos, out=acceleration)
        np.multiply(acceleration, self.kp, out=acceleration)
        np.add(qdd_d, acceleration, out=acceleration)
        np.subtract(qd_d, data.qvel, out=term)
        np.multiply(term, self.kd, out=term)
        np.add(acceleration, term, out=acceleration)
        mujoco.mj_mulM(model, data, command, acceleration)
        np.subtract(data.qfrc_bias, data.qfrc_passive, out=term)
        np.add(command, term, out=command)
        np.maximum(command, b["lower"], out=out)
        np.minimum(out, b["upper"], out=out)
        return bool(np.count_nonzero(np.not_equal(out, command, out=b["mask"])))
