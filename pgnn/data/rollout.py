"""Simulate one circle under computed-torque control and record the samples the models learn from.

At every simulation step the controller computes the torque from the current state; on
every ``timestep * record_hz``-th step the state, the applied torque, MuJoCo's
forward-dynamics acceleration for that state and torque (the label) and the contact
quantities are recorded.
"""

from __future__ import annotations

import mujoco
import numpy as np

from pgnn.data.circles import Circle, desired_tip_path
from pgnn.data.controller import ComputedTorque
from pgnn.data.ik import IKSettings, solve_path, tip_pose
from pgnn.data.scene import Scene
from pgnn.data.spline import periodic_cubic_spline
from pgnn.errors import ConfigError, IKError

# The arrays of one sample, in the order and with the shapes they are stored (per sample).
# All are float64 except ``traj`` (int64).
SAMPLE_FIELDS: dict[str, tuple[int, ...]] = {
    "q": (7,),
    "qd": (7,),
    "tau": (7,),
    "qdd": (7,),
    "phi": (),
    "u": (3,),
    "jc": (3, 7),
    "jdot_qd": (3,),
    "tip_pos": (3,),
    "tip_dist": (),
    "traj": (),
    "t": (),
}


def step_counts(sim_cfg, period_s: float, *, key_prefix: str = "env") -> tuple[int, int]:
    """(simulation steps per recorded sample, recorded samples per trajectory)."""
    substeps = 1.0 / (sim_cfg.record_hz * sim_cfg.timestep)
    if not sim_cfg.record_hz > 0 or abs(substeps - round(substeps)) > 1e-9 or round(substeps) < 1:
        raise ConfigError(
            f"{key_prefix}.sim.record_hz={sim_cfg.record_hz} with {key_prefix}.sim.timestep={sim_cfg.timestep}: "
            "1 / (record_hz * timestep) must be a whole number of simulation steps >= 1"
        )
    samples = period_s * sim_cfg.record_hz
    if abs(samples - round(samples)) > 1e-9 or round(samples) < 1:
        raise ConfigError(
            f"{key_prefix}.period_s={period_s} must be a whole number of samples at {sim_cfg.record_hz} Hz"
        )
    return round(substeps), round(samples)


def plan_joint_path(scene: Scene, circle: Circle, env_cfg) -> tuple[np.ndarray, np.ndarray]:
    """IK waypoints of the circle and the start configuration (the first waypoint lifted onto the surface).

    Returns:
        q_waypoints (K, 7) and q_start (7,).

    Raises:
        IKError: naming the trajectory, waypoint and target the arm cannot reach.
    """
    plane = scene.plane
    targets = desired_tip_path(
        circle, plane=plane, waypoints=env_cfg.circle.waypoints, press_depth=env_cfg.circle.press_depth
    )
    axis = -plane.normal  # the cone axis is held perpendicular to the plane, apex towards it
    settings = IKSettings.from_config(env_cfg.ik)
    # Two laps: the second starts where the first ended, so the joint path closes on itself
    # (the redundant posture reached after a lap, not the one reached from home, starts it).
    q_way, failure = None, None
    q_from = scene.home_qpos
    for _ in range(2):
        q_way, failure = solve_path(
            scene.model,
            site=scene.tip_site,
            targets=targets,
            axis=axis,
            q_start=q_from,
            q_rest=scene.home_qpos,
            settings=settings,
        )
        if failure is not None:
            break
        q_from = q_way[-1]
    start = targets[0].copy()
    lift = plane.signed_distance(start)
    if lift < 0:  # start on the surface, not inside it
        start[2] += -lift / plane.normal[2]
    if failure is None:
        q_start, failure = solve_path(
            scene.model,
            site=scene.tip_site,
            targets=start[None],
            axis=axis,
            q_start=q_way[0],
            q_rest=scene.home_qpos,
            settings=settings,
        )
    if failure is not None:
        raise IKError(
            f"trajectory {circle.index} (radius {circle.radius} m, centre {np.round(circle.centre, 4).tolist()}): "
            f"IK failed at waypoint {failure.waypoint}, target {np.round(failure.target, 4).tolist()} m "
            f"(residual {failure.position_error * 1e3:.2f} mm, axis {np.rad2deg(failure.axis_error):.3f} deg); "
            "the arm cannot reach it with the cone perpendicular to the plane. "
            "Move env.plane.pos / env.circle.centre closer or use smaller radii or offsets."
        )
    return q_way, q_start[0]


def rollout(
    scene: Scene, circle: Circle, env_cfg, *, q_waypoints: np.ndarray, q_start: np.ndarray
) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """Simulate one circle and record it.

    Args:
        scene: the compiled scene.
        circle: the circle to trace.
        env_cfg: the ``env`` config node.
        q_waypoints, q_start: the joint path from ``plan_joint_path``.

    Returns:
        arrays: one entry per ``SAMPLE_FIELDS`` key, leading dimension = samples.
        stats: contact fraction, contact on/off switches, torque-saturation fraction and
            RMS tip tracking error (mm) in free motion and in contact.
    """
    model = scene.model
    period = float(env_cfg.period_s)
    substeps, n_samples = step_counts(env_cfg.sim, period)
    times = np.arange(n_samples * substeps) * model.opt.timestep
    q_ref, qd_ref, qdd_ref = periodic_cubic_spline(q_waypoints, period=period, times=times)
    controller = ComputedTorque(
        kp=float(env_cfg.controller.kp), kd=float(env_cfg.controller.kd), torque_limits=scene.torque_limits
    )

    data = mujoco.MjData(model)
    data.qpos[:] = q_start
    data.qvel[:] = qd_ref[0]
    out = {
        k: np.zeros((n_samples, *shape), dtype=np.int64 if k == "traj" else float) for k, shape in SAMPLE_FIELDS.items()
    }
    saturated = np.zeros(n_samples, dtype=bool)
    jacp = np.zeros((3, model.nv))
    jdot = np.zeros((3, model.nv))

    for step in range(n_samples * substeps):
        mujoco.mj_step1(model, data)
        tau, clipped = controller(model, data, q_ref[step], qd_ref[step], qdd_ref[step])
        data.ctrl[:] = tau
        record = step % substeps == 0
        if record:
            j = step // substeps
            out["q"][j] = data.qpos
            out["qd"][j] = data.qvel
            out["tau"][j] = tau
            out["t"][j] = times[step]
            saturated[j] = clipped
            _record_contact(scene, data, out, j, jacp, jdot)
        mujoco.mj_step2(model, data)
        if record:
            out["qdd"][j] = data.qacc  # forward dynamics at the recorded (q, qd, tau)
    out["traj"][:] = circle.index
    out["tip_dist"][:] = scene.plane.signed_distance(out["tip_pos"])
    return out, _stats(scene, out, saturated, q_ref[::substeps])


def _record_contact(scene: Scene, data: mujoco.MjData, out: dict, j: int, jacp: np.ndarray, jdot: np.ndarray) -> None:
    model = scene.model
    out["tip_pos"][j] = data.site_xpos[scene.tip_site]
    for c in data.contact[: data.ncon]:
        pair = {int(c.geom[0]), int(c.geom[1])}
        if pair != {scene.tip_geom, scene.plane_geom}:
            continue
        normal = c.frame[:3]  # MuJoCo: points from geom[0] to geom[1]
        out["u"][j] = normal if c.geom[0] == scene.plane_geom else -normal
        out["phi"][j] = 1.0
        point = c.pos.copy()
        mujoco.mj_jac(model, data, jacp, None, point, scene.cone_body)
        mujoco.mj_jacDot(model, data, jdot, None, point, scene.cone_body)
        out["jc"][j] = jacp
        out["jdot_qd"][j] = jdot @ data.qvel
        return


def _stats(scene: Scene, out: dict, saturated: np.ndarray, q_ref: np.ndarray) -> dict[str, float]:
    model = scene.model
    scratch = mujoco.MjData(model)
    desired = np.empty((len(q_ref), 3))
    for j, q in enumerate(q_ref):
        scratch.qpos[:] = q
        mujoco.mj_kinematics(model, scratch)
        desired[j] = tip_pose(model, scratch, scene.tip_site)[0]
    error = np.linalg.norm(out["tip_pos"] - desired, axis=1) * 1e3
    contact = out["phi"] > 0.5

    def rms(mask: np.ndarray) -> float | None:
        return float(np.sqrt(np.mean(error[mask] ** 2))) if mask.any() else None

    return {
        "contact_fraction": float(contact.mean()),
        "contact_switches": int(np.count_nonzero(np.diff(contact.astype(int)))),
        "torque_saturation_fraction": float(saturated.mean()),
        "tracking_rms_free_mm": rms(~contact),
        "tracking_rms_contact_mm": rms(contact),
        "min_tip_dist_mm": float(out["tip_dist"].min() * 1e3),
    }
