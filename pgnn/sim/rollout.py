"""Simulate circles under computed-torque control, one alone or several in lockstep, and record the samples the
models learn from.

At every simulation step the controller computes the torque from the current state; on
every ``timestep * record_hz``-th step the state, the applied torque, MuJoCo's
forward-dynamics acceleration for that state and torque (the label) and the contact
quantities are recorded.

Clean starts: the arm is simulated for ``env.sim.settle_s`` before the recorded circle,
tracking the same periodic reference (so it has already traced the end of the circle
when recording starts at t = 0). The start pose is the reference at t = -settle_s, lifted
onto the surface where the reference lies under it; the transient of that start (the
controller pressing the lifted tip onto the plane) dies out before anything is recorded.

The contact quantities (phi, u, J_c, J̇_c q̇, M⁻¹J_cᵀu, with ``env.phi.tolerance``) are
``pgnn.sim.contact``'s, the same the closed-loop harness gives a model.

With ``env.excitation`` a dither (``pgnn.sim.excitation``) is added to the controller's torque at
every step, settling phase included; the recorded torque is the applied one (after the dither and
the clipping to the motor limits), and the label is MuJoCo's acceleration for it.
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np

from pgnn.errors import ConfigError, IKError
from pgnn.sim.circles import Circle, desired_tip_path
from pgnn.sim.contact import ContactScratch, record_contact
from pgnn.sim.controller import ComputedTorque
from pgnn.sim.excitation import DitherAdder, Excitation, trajectory_rng
from pgnn.sim.ik import IKSettings, solve_path, tip_pose
from pgnn.sim.observation import Observation, measure
from pgnn.sim.scene import Scene
from pgnn.sim.spline import periodic_cubic_spline

# The arrays of one sample, in the order and with the shapes they are stored (per sample).
# All are float64 except ``traj`` (int64). q, qd, tau, qdd are what the models see (measured,
# in the noisy regime); the ``*_true`` fields are MuJoCo's state, the applied torque and the
# forward-dynamics label (equal to q, qd, tau, qdd when env.observation.kind is exact).
SAMPLE_FIELDS: dict[str, tuple[int, ...]] = {
    "q": (7,),
    "qd": (7,),
    "tau": (7,),
    "qdd": (7,),
    "phi": (),
    "u": (3,),
    "jc": (3, 7),
    "jdot_qd": (3,),
    "minv_a": (7,),
    "tip_pos": (3,),
    "tip_dist": (),
    "traj": (),
    "t": (),
    "q_true": (7,),
    "qd_true": (7,),
    "tau_true": (7,),
    "qdd_true": (7,),
}
TRUE_FIELDS = {"q": "q_true", "qd": "qd_true", "tau": "tau_true", "qdd": "qdd_true"}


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


def settle_steps(env_cfg) -> int:
    """Unrecorded simulation steps before the recorded circle (``env.sim.settle_s``)."""
    return round(float(env_cfg.sim.settle_s) / float(env_cfg.sim.timestep))


def simulation_steps(env_cfg) -> np.ndarray:
    """The steps one trajectory simulates: step 0 is t = 0, the first recorded sample; negative
    steps are the settling phase; steps after the circle are a measured observation's filter margin."""
    substeps, n_samples = step_counts(env_cfg.sim, float(env_cfg.period_s))
    margin = Observation.from_config(env_cfg.observation).margin_steps(float(env_cfg.sim.timestep))
    return np.arange(-settle_steps(env_cfg), n_samples * substeps + margin)


def trajectory_dither(env_cfg, index: int, *, timestep: float) -> np.ndarray | None:
    """Trajectory ``index``'s dither (``env.excitation``), one row per step of ``simulation_steps``, N m; None
    without excitation. Seeded by ``env.seed`` and the index: the generation adds it, and
    ``pgnn.sim.reference`` replays it."""
    excitation = Excitation.from_env(env_cfg)
    return excitation.torque(len(simulation_steps(env_cfg)), timestep, trajectory_rng(env_cfg.seed, index))


def plan_joint_path(scene: Scene, circle: Circle, env_cfg) -> tuple[np.ndarray, np.ndarray]:
    """IK waypoints of the circle and the start configuration of the settling phase.

    The start is the joint reference at t = -settle_s; where its tip lies under the
    surface, it is lifted onto the surface (IK from the reference posture).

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
    q_start = None
    if failure is None:
        q_start, failure = _start_pose(scene, env_cfg, q_way, axis=axis, settings=settings)
    if failure is not None:
        raise IKError(
            f"trajectory {circle.index} (radius {circle.radius} m, centre {np.round(circle.centre, 4).tolist()}): "
            f"IK failed at waypoint {failure.waypoint}, target {np.round(failure.target, 4).tolist()} m "
            f"(residual {failure.position_error * 1e3:.2f} mm, axis {np.rad2deg(failure.axis_error):.3f} deg); "
            "the arm cannot reach it with the cone perpendicular to the plane. "
            "Move env.plane.pos / env.circle.centre closer or use smaller radii or offsets."
        )
    return q_way, q_start


def _start_pose(scene: Scene, env_cfg, q_way: np.ndarray, *, axis: np.ndarray, settings: IKSettings):
    """The reference at t = -settle_s, lifted onto the surface if its tip is under it; (q, IKFailure | None)."""
    t0 = -settle_steps(env_cfg) * float(env_cfg.sim.timestep)
    q_ref, _, _ = periodic_cubic_spline(q_way, period=float(env_cfg.period_s), times=np.array([t0]))
    scratch = mujoco.MjData(scene.model)
    scratch.qpos[:] = q_ref[0]
    mujoco.mj_kinematics(scene.model, scratch)
    start = tip_pose(scene.model, scratch, scene.tip_site)[0]
    lift = scene.plane.signed_distance(start)
    if lift >= 0:
        return q_ref[0], None
    start[2] += -lift / scene.plane.normal[2]  # start on the surface, not inside it
    q, failure = solve_path(
        scene.model,
        site=scene.tip_site,
        targets=start[None],
        axis=axis,
        q_start=q_ref[0],
        q_rest=q_ref[0],  # the posture nearest the reference: only the lift differs, no slow null-space error
        settings=settings,
    )
    return q[0], failure


def rollout(
    scene: Scene, circle: Circle, env_cfg, *, q_waypoints: np.ndarray, q_start: np.ndarray
) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """Simulate the settling phase and one circle, and record the circle.

    Args:
        scene: the compiled scene.
        circle: the circle to trace.
        env_cfg: the ``env`` config node.
        q_waypoints, q_start: the joint path from ``plan_joint_path``.

    Returns:
        arrays: one entry per ``SAMPLE_FIELDS`` key, leading dimension = samples.
        stats: contact fraction, contact on/off switches, torque-saturation fraction,
            RMS tip tracking error (mm) in free motion and in contact, and the RMS error of
            the observed qdd against the label (0 for an exact observation).
    """
    return rollouts(scene, [circle], env_cfg, plans=[(q_waypoints, q_start)])[0]


def rollouts(
    scene: Scene, circles: Sequence[Circle], env_cfg, *, plans: Sequence[tuple[np.ndarray, np.ndarray]]
) -> list[tuple[dict[str, np.ndarray], dict[str, float]]]:
    """``rollout`` of several circles (``plans``: their ``plan_joint_path``), simulated in lockstep: one
    controller call per simulation step for all of them (``ComputedTorque.torques_into``), MuJoCo's
    steps per trajectory. Each trajectory's arrays and stats are bit for bit those it has alone."""
    steps = simulation_steps(env_cfg)
    times = steps * scene.model.opt.timestep
    references = [periodic_cubic_spline(q_way, period=float(env_cfg.period_s), times=times) for q_way, _ in plans]
    dithers = [trajectory_dither(env_cfg, c.index, timestep=scene.model.opt.timestep) for c in circles]
    outs, saturated, q_stream, rows = _simulate(
        scene, env_cfg, steps, times, references=references, q_starts=[q for _, q in plans], dithers=dithers
    )
    results = []
    for r, circle in enumerate(circles):
        out = outs[r]
        out["traj"][:] = circle.index
        out["tip_dist"][:] = scene.plane.signed_distance(out["tip_pos"])
        _observe(scene, env_cfg, circle, out, q_stream=q_stream[r], rows=rows)
        stats = _stats(scene, out, saturated[r], references[r][0][rows])
        if dithers[r] is not None:  # N m per joint, at the recorded samples (the target level is over the whole stream)
            stats["dither_rms"] = np.sqrt(np.mean(dithers[r][rows] ** 2, axis=0)).round(6).tolist()
        results.append((out, stats))
    return results


_NOISE_STREAM = 1  # seeds a trajectory's measurement noise apart from its circle (both derive from env.seed)


def _simulate(
    scene: Scene,
    env_cfg,
    steps: np.ndarray,
    times: np.ndarray,
    *,
    references: Sequence[tuple],
    q_starts: Sequence[np.ndarray],
    dithers: Sequence[np.ndarray | None],
):
    """Step MuJoCo under the controller along each reference (q, qd, qdd at ``steps``), all trajectories in
    lockstep, recording the circles' samples.

    ``dithers`` (one row per step, N m; None for all without excitation) are added to the controller's
    torques and the sums clipped to the motor limits (``pgnn.sim.excitation.DitherAdder``).

    Returns:
        Per trajectory, the samples (``SAMPLE_FIELDS``; the measured fields and ``traj``, ``tip_dist`` not
        yet filled); (R, samples) whether each sample's torque was clipped; (R, steps, nq) q at every step;
        and the step index of each sample.
    """
    model = scene.model
    substeps, n_samples = step_counts(env_cfg.sim, float(env_cfg.period_s))
    tolerance = float(env_cfg.phi.tolerance)
    controller = ComputedTorque.from_config(env_cfg.controller, torque_limits=scene.torque_limits)
    rows, sample_of_step = _sample_schedule(steps, substeps, n_samples)
    desired = [np.stack([ref[i] for ref in references], axis=1) for i in range(3)]  # (steps, R, nv): a step's rows
    dither = None if dithers[0] is None else np.stack(dithers, axis=1)  # an env's trajectories all have one or none
    datas = _start(model, q_starts, [ref[1][0] for ref in references])
    n = len(datas)
    out = [
        {
            k: np.zeros((n_samples, *shape), dtype=np.int64 if k == "traj" else float)
            for k, shape in SAMPLE_FIELDS.items()
        }
        for _ in datas
    ]
    saturated = np.zeros((n, n_samples), dtype=bool)
    q_stream = np.empty((n, len(steps), model.nq))
    scratch = ContactScratch(model)
    # views into each data's own buffers (bound once: an attribute of MjData builds a new view at every access)
    views = [(data.qpos, data.qvel, data.qacc, data.ctrl) for data in datas]
    qvel, tau = np.empty((n, model.nv)), np.empty((n, model.nv))
    dithering = DitherAdder(scene.torque_limits, rows=n)

    for k, j in enumerate(sample_of_step.tolist()):
        for r, data in enumerate(datas):
            mujoco.mj_step1(model, data)
            q_stream[r, k], qvel[r] = views[r][0], views[r][1]
        clipped = controller.torques_into(tau, model, datas, q_stream[:, k], qvel, *(d[k] for d in desired))
        clipped = clipped.any(axis=1)
        if dither is not None:
            clipped |= dithering.add_rows(tau, dither[k])
        _apply_and_step(scene, datas, views, tau, out, j, times[k], scratch, tolerance)
        if j >= 0:
            saturated[:, j] = clipped
    return out, saturated, q_stream, rows


def _apply_and_step(scene: Scene, datas, views, tau: np.ndarray, out: list, j: int, t: float, scratch, tolerance):
    """Each trajectory's torque ``tau[r]`` applied, its sample ``j`` recorded (none where ``j < 0``), and
    ``mj_step2``, which leaves the label: the forward dynamics at the recorded (q, qd, tau)."""
    for r, data in enumerate(datas):
        qpos, qvel, qacc, ctrl = views[r]
        ctrl[:] = tau[r]
        if j >= 0:
            record = out[r]
            record["q_true"][j], record["qd_true"][j], record["tau_true"][j] = qpos, qvel, tau[r]
            record["t"][j] = t
            record_contact(scene, data, record, j, scratch, tolerance)
        mujoco.mj_step2(scene.model, data)
        if j >= 0:
            record["qdd_true"][j] = qacc


def _start(model: mujoco.MjModel, q_starts: Sequence[np.ndarray], qd_starts: Sequence[np.ndarray]) -> list:
    """One MjData per trajectory at its start state."""
    datas = [mujoco.MjData(model) for _ in q_starts]
    for data, q, qd in zip(datas, q_starts, qd_starts, strict=True):
        data.qpos[:], data.qvel[:] = q, qd
    return datas


def _sample_schedule(steps: np.ndarray, substeps: int, n_samples: int) -> tuple[np.ndarray, np.ndarray]:
    """The step index of each sample (every ``substeps``-th step of the circle, from t = 0), and for
    every step the sample it records (-1: none)."""
    rows = np.flatnonzero((steps >= 0) & (steps < n_samples * substeps) & (steps % substeps == 0))
    sample_of_step = np.full(len(steps), -1)
    sample_of_step[rows] = np.arange(n_samples)
    return rows, sample_of_step


def _observe(scene: Scene, env_cfg, circle: Circle, out: dict, *, q_stream: np.ndarray, rows: np.ndarray) -> None:
    """Fill the fields the models see (q, qd, tau, qdd): measured from the stream, or the true ones."""
    observation = Observation.from_config(env_cfg.observation)
    if observation.measured:
        rng = np.random.default_rng([int(env_cfg.seed), circle.index, _NOISE_STREAM])
        measured = measure(
            observation, q_stream=q_stream, tau=out["tau_true"], rows=rows, timestep=scene.model.opt.timestep, rng=rng
        )
        for key in TRUE_FIELDS:
            out[key] = measured[key]
    else:
        for key, true in TRUE_FIELDS.items():
            out[key] = out[true].copy()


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
        "qdd_observation_rms": float(np.sqrt(np.mean((out["qdd"] - out["qdd_true"]) ** 2))),  # rad/s^2; 0 if exact
    }
