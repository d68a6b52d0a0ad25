"""One simulation step of a model's q̈, taken as MuJoCo's integrator takes it.

The closed-loop harness steps the model as MuJoCo's integrator steps the arm, so that MuJoCo's
own forward dynamics run through it reproduces MuJoCo (tests/test_closed_loop.py). With
``euler`` and ``implicitfast`` (the env default) and this scene (torque motors, joint damping
D, no tendons or fluid), MuJoCo integrates the joint damping implicitly: the velocity update
uses ``a = (M + h D)^{-1} M q̈`` instead of q̈, where q̈ is the forward-dynamics acceleration
(the model's target), M the joint-space inertia (MuJoCo's, at the model's state) and h the
timestep; then ``q̇ += h a`` and ``q += h q̇`` (semi-implicit Euler). The step is the same
discretisation of the same continuous dynamics, not extra physics handed to the model: as
h -> 0 it becomes the plain ``q̇ += h q̈`` (here the two differ by h D M^{-1} ~ 1 % per step on
the wrist joints). ``implicit`` (which also needs the velocity derivative of the Coriolis
forces) and ``rk4`` (four model calls per step) are not supported and raise ConfigError.
"""

from __future__ import annotations

import mujoco
import numpy as np

from pgnn.errors import ConfigError
from pgnn.sim.scene import INTEGRATORS

INTEGRATOR_NAMES = {int(value): name for name, value in INTEGRATORS.items()}  # MuJoCo's integrator -> its name


def huge_values_allowed() -> np.errstate:
    """A diverging model's state may be finite but huge: overflow there is a result, reported, not a warning."""
    return np.errstate(over="ignore", invalid="ignore")


def implicit_damping(model: mujoco.MjModel) -> np.ndarray:
    """(nv,) the velocity-force derivative MuJoCo's integrator treats implicitly: -diag of it, N m s/rad.

    Raises:
        ConfigError: an integrator (or force) this harness does not reproduce.
    """
    integrator = int(model.opt.integrator)
    name = INTEGRATOR_NAMES.get(integrator, str(integrator))
    if integrator == int(mujoco.mjtIntegrator.mjINT_EULER):
        implicit = not model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_EULERDAMP
    elif integrator == int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST):
        implicit = True
        # implicitfast differentiates every velocity-dependent force but the Coriolis terms; in this
        # scene that is the joint damping alone. Anything else would need its own derivative.
        other = (
            model.ntendon > 0
            or np.any(model.actuator_biastype != mujoco.mjtBias.mjBIAS_NONE)
            or np.any(model.actuator_gaintype != mujoco.mjtGain.mjGAIN_FIXED)
            or model.opt.density > 0
            or model.opt.viscosity > 0
        )
        if other:
            raise ConfigError(
                "the scene has velocity-dependent forces besides joint damping (tendons, actuator "
                "dynamics or fluid); the closed-loop harness reproduces implicitfast only without them"
            )
    else:
        raise ConfigError(
            f"env.sim.integrator={name!r}: the closed-loop harness integrates like MuJoCo's "
            "'euler' and 'implicitfast' only (allowed: euler, implicitfast)"
        )
    if model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_DAMPER:
        implicit = False
    return model.dof_damping.copy() if implicit else np.zeros(model.nv)


def integrate(
    q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, *, mass: np.ndarray, damping: np.ndarray, timestep: float
) -> tuple[np.ndarray, np.ndarray]:
    """One step as MuJoCo takes it (module docstring): (B, 7) q, qd, qdd; (B, 7, 7) M; (7,) D -> (q, qd) next.

    A row whose q̈ is non-finite steps to NaN.
    """
    with huge_values_allowed():  # a blown-up model is detected from the result, not from warnings
        finite = np.isfinite(qdd).all(axis=1)
        accel = np.full_like(qdd, np.nan)
        if finite.any():
            lhs = mass[finite] + timestep * np.diag(damping)
            rhs = np.einsum("bij,bj->bi", mass[finite], qdd[finite])
            accel[finite] = np.linalg.solve(lhs, rhs[..., None])[..., 0]
        qd_next = qd + timestep * accel
        q_next = q + timestep * qd_next
    return q_next, qd_next
