"""Joint-space computed-torque control.

tau = M(q) (qdd_d + Kp (q_d - q) + Kd (qd_d - qd)) + h(q, qd), where h is MuJoCo's bias
force (Coriolis, centrifugal, gravity) minus its passive force (the joints' viscous
damping), both evaluated at the current state. The command is clipped to the motor
limits; what is returned is the torque actually applied.

The law runs at every simulation step, so it is written as ufuncs into preallocated buffers: the
same floating-point operations, in the same order, as the expression above, without allocating
seven-element arrays at 1 kHz (about 3x less Python time per step). ``torques_into`` computes it for
R states at once (the closed-loop rollouts' rows): each elementwise step is one ufunc on (R, nv)
arrays, which computes every row exactly as alone, and only M(q) times the acceleration is MuJoCo's,
row by row. One row (``torque_into``: the generation loop) is the same function with R = 1.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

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
        object.__setattr__(self, "_buffers", {"lower": -limits, "upper": limits.copy(), "rows": {}})

    def _rows(self, rows: int) -> tuple:
        """Scratch buffers for ``rows`` states (acceleration, term, command, mask) and their rows' views
        (bound once: a row view costs as much as an ufunc on seven numbers), made once per row count."""
        scratch = self._buffers["rows"].get(rows)
        if scratch is None:
            nv = len(self._buffers["upper"])
            acceleration, term, command = (np.empty((rows, nv)) for _ in range(3))
            views = [(command[r], acceleration[r], term[r]) for r in range(rows)]
            scratch = (acceleration, term, command, np.empty((rows, nv), dtype=bool), views)
            self._buffers["rows"][rows] = scratch
        return scratch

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

        ``torques_into`` of the one state in ``data``.
        """
        clipped = self.torques_into(
            out[None], model, (data,), data.qpos[None], data.qvel[None], q_d[None], qd_d[None], qdd_d[None]
        )
        return bool(np.count_nonzero(clipped))

    def torques_into(
        self,
        out: np.ndarray,
        model: mujoco.MjModel,
        datas: Sequence[mujoco.MjData],
        q: np.ndarray,
        qd: np.ndarray,
        q_d: np.ndarray,
        qd_d: np.ndarray,
        qdd_d: np.ndarray,
    ) -> np.ndarray:
        """Write the applied torque of R states into ``out`` ((R, nv) float64); return which joints clipped.

        Row r is the torque at ``datas[r]``'s state (``q[r]``, ``qd[r]``: its ``qpos`` and ``qvel``; the
        data after ``mj_step1`` or ``mj_fwdPosition`` + ``mj_fwdVelocity``) for the reference row r of
        ``q_d``, ``qd_d``, ``qdd_d``, bit for bit the law of the module docstring as numpy evaluates it
        left to right: ``qdd_d + kp * (q_d - q) + kd * (qd_d - qd)``, then ``M @ that + (bias - passive)``,
        then ``clip(tau, -limits, limits)`` (as ``minimum(maximum(tau, -limits), limits)``).

        Returns:
            (R, nv) bool, True where a joint's torque was clipped (a scratch buffer: read it before the
            next call).
        """
        acceleration, term, command, mask, rows = self._rows(len(datas))
        np.subtract(q_d, q, out=acceleration)
        np.multiply(acceleration, self.kp, out=acceleration)
        np.add(qdd_d, acceleration, out=acceleration)
        np.subtract(qd_d, qd, out=term)
        np.multiply(term, self.kd, out=term)
        np.add(acceleration, term, out=acceleration)
        for data, (command_r, acceleration_r, term_r) in zip(datas, rows, strict=True):
            mujoco.mj_mulM(model, data, command_r, acceleration_r)
            np.subtract(data.qfrc_bias, data.qfrc_passive, out=term_r)
        np.add(command, term, out=command)
        np.maximum(command, self._buffers["lower"], out=out)
        np.minimum(out, self._buffers["upper"], out=out)
        return np.not_equal(out, command, out=mask)
