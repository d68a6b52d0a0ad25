"""A recorded trajectory at the simulation rate: the reference the closed-loop harness scores a model against.

The dataset holds samples at ``record_hz`` only, while the controller and the torque change
at every simulation step. Each test trajectory is therefore simulated once more by MuJoCo
(``mj_step1``/``mj_step2``, exactly as ``rollout``) from its recorded start, with its circle
and joint path re-planned from the env config (``sample_circles`` and ``plan_joint_path``,
deterministic in ``env.seed``); the re-simulation is checked against every recorded sample
(``REPRODUCTION_ATOL``) and gives the reference at the simulation rate: states, applied
torques and the tip path.

Excited data (``env.excitation``): the re-simulation that is checked adds the trajectory's dither
again (``trajectory_dither``, as the generation added it), and the reference is then simulated
once more from the same recorded start under the controller alone. A rollout runs the controller
alone, as a controller using the model would, so its reference is MuJoCo's own path under the
same torques; the recorded, dithered path only shows that data and config agree. (The circle and
joint path are those of the undithered data: one task for both excitations, from a start that the
dithered settling phase moved slightly.)
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import mujoco
import numpy as np

from pgnn.errors import ConfigError
from pgnn.sim.circles import Circle
from pgnn.sim.controller import ComputedTorque
from pgnn.sim.excitation import DitherAdder
from pgnn.sim.rollout import plan_joint_path, settle_steps, step_counts, trajectory_dither
from pgnn.sim.scene import Scene
from pgnn.sim.spline import periodic_cubic_spline

# Re-simulation is the same computation on the same inputs (warm start off, so no hidden solver
# state): it reproduces the recorded samples to round-off, far inside this bound (rad, rad/s, m).
REPRODUCTION_ATOL = 1e-9


@dataclasses.dataclass(frozen=True)
class ReferenceTrajectory:
    """One recorded trajectory at the simulation rate, as MuJoCo simulated it (N simulation steps).

    Attributes:
        index: trajectory index within the environment.
        timestep: simulation timestep h, s.
        substeps: simulation steps per recorded sample.
        q_d, qd_d, qdd_d: (N, 7) the controller's joint reference at steps 0..N-1 (rad, rad/s, rad/s^2).
        q, qd: (N + 1, 7) MuJoCo's state at steps 0..N (state k is at t = k h), rad and rad/s.
        tau: (N, 7) torque applied during step k, N m.
        tip: (N + 1, 3) cone-tip position at states 0..N, m.
    """

    index: int
    timestep: float
    substeps: int
    q_d: np.ndarray
    qd_d: np.ndarray
    qdd_d: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    tip: np.ndarray

    @property
    def n_steps(self) -> int:
        return len(self.tau)


def reference_trajectory(
    *, scene: Scene, env_cfg, circle: Circle, recorded: Mapping[str, np.ndarray]
) -> ReferenceTrajectory:
    """Re-plan one recorded trajectory and simulate it again at the simulation rate, from its recorded start.

    Args:
        scene: the env's compiled scene.
        env_cfg: the ``env`` config the data was generated with.
        circle: the trajectory's circle (``sample_circles``).
        recorded: that trajectory's samples in time order (``SAMPLE_FIELDS`` keys; ``q_true``,
            ``qd_true``, ``tau_true``, ``tip_pos`` and ``t`` are used), leading dimension = samples.

    Raises:
        ConfigError: the samples are not the ones this env config produces (another config,
            MuJoCo or Menagerie version).
    """
    h = float(scene.model.opt.timestep)
    period = float(env_cfg.period_s)
    substeps, n_samples = step_counts(env_cfg.sim, period)
    if len(recorded["t"]) != n_samples or abs(float(recorded["t"][0])) > 1e-12:
        raise ConfigError(
            f"trajectory {circle.index}: {len(recorded['t'])} samples from t = {float(recorded['t'][0])} s; "
            f"env {env_cfg.name} records {n_samples} from t = 0 (pass one whole trajectory in time order)"
        )
    q_way, _ = plan_joint_path(scene, circle, env_cfg)
    n = n_samples * substeps
    q_d, qd_d, qdd_d = periodic_cubic_spline(q_way, period=period, times=np.arange(n) * h)
    controller = ComputedTorque.from_config(env_cfg.controller, torque_limits=scene.torque_limits)
    dither = trajectory_dither(env_cfg, circle.index, timestep=h)
    if dither is not None:  # the stream starts with the settling phase; step 0 is the first recorded sample
        dither = dither[settle_steps(env_cfg) :][:n]
    joint_reference = (q_d, qd_d, qdd_d)
    q, qd, tau, tip = _simulate(scene, controller, joint_reference, recorded=recorded, dither=dither)
    ours = {"q": q, "qd": qd, "tau": tau, "tip": tip}
    _check_reproduction(ours, recorded, rows=np.arange(n_samples) * substeps, index=circle.index, env_cfg=env_cfg)
    if dither is not None:  # checked; the reference is the controller alone (module docstring)
        q, qd, tau, tip = _simulate(scene, controller, joint_reference, recorded=recorded, dither=None)
    return ReferenceTrajectory(
        index=circle.index, timestep=h, substeps=substeps, q_d=q_d, qd_d=qd_d, qdd_d=qdd_d, q=q, qd=qd, tau=tau, tip=tip
    )


def _simulate(
    scene: Scene,
    controller: ComputedTorque,
    joint_reference: tuple,
    *,
    recorded: Mapping[str, np.ndarray],
    dither: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``rollout``'s loop from the recorded state at t = 0 along (q_d, qd_d, qdd_d) of N steps, the dither
    (N, 7) added to the torque where given: q, qd, tau, tip."""
    model = scene.model
    q_d, qd_d, qdd_d = joint_reference
    n = len(q_d)
    data = mujoco.MjData(model)
    data.qpos[:] = recorded["q_true"][0]
    data.qvel[:] = recorded["qd_true"][0]
    q, qd, tip = np.empty((n + 1, model.nq)), np.empty((n + 1, model.nv)), np.empty((n + 1, 3))
    tau = np.empty((n, model.nu))
    dithering = DitherAdder(scene.torque_limits) if dither is not None else None
    for k in range(n):
        mujoco.mj_step1(model, data)
        q[k], qd[k], tip[k] = data.qpos, data.qvel, data.site_xpos[scene.tip_site]
        tau[k], _ = controller(model, data, q_d[k], qd_d[k], qdd_d[k])
        if dithering is not None:
            dithering.add(tau[k], dither[k])
        data.ctrl[:] = tau[k]
        mujoco.mj_step2(model, data)
    mujoco.mj_kinematics(model, data)
    q[n], qd[n], tip[n] = data.qpos, data.qvel, data.site_xpos[scene.tip_site]
    return q, qd, tau, tip


_RECORDED_KEYS = {"q": "q_true", "qd": "qd_true", "tau": "tau_true", "tip": "tip_pos"}  # ours -> the dataset's


def _check_reproduction(
    ours: Mapping[str, np.ndarray], recorded: Mapping[str, np.ndarray], *, rows: np.ndarray, index: int, env_cfg
) -> None:
    """Raise ConfigError unless the re-simulation's ``rows`` match trajectory ``index``'s recorded samples."""
    for name, key in _RECORDED_KEYS.items():
        error = np.abs(ours[name][rows] - recorded[key]).max(axis=1)
        if not error.max() <= REPRODUCTION_ATOL:
            j = int(np.argmax(error))
            raise ConfigError(
                f"trajectory {index} of env {env_cfg.name}: simulated again from its recorded start, "
                f"{name} differs from the recorded {key} by {error[j]:.3g} at t = {float(recorded['t'][j])} s "
                f"(allowed {REPRODUCTION_ATOL}); the data does not come from this env config (or from this "
                "MuJoCo / Menagerie version). Pass the config the dataset was generated with (meta.json 'config')."
            )
