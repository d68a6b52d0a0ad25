"""Closed-loop and open-loop rollouts of a learned forward-dynamics model, scored against MuJoCo.

A model is a ``Predict``: ``predict(q, qd, tau, u, phi, *, jc, minv_a, jdot_qd) -> qdd`` on
numpy float64 arrays in physical units, the inputs in ``pgnn.data``'s order and, keyword-only,
the contact geometry a projected model projects with (``DynamicsModule.predict``; other models
ignore it). It replaces MuJoCo's forward dynamics and nothing else:

- Closed loop: from a recorded trajectory's state at t = 0, the data generation's
  computed-torque controller (``ComputedTorque``, same gains, same reference) computes τ
  from the model's own state at every simulation step; u, φ, J_c, M⁻¹J_cᵀu and J̇_c q̇ come
  from MuJoCo's kinematics, mass matrix and collision detection at that state, defined exactly
  as in the dataset (``pgnn.sim.contact``, ``env.phi.tolerance`` included); the model's
  q̈ is integrated at ``env.sim.timestep``.
- Open loop: from recorded states every ``stride`` samples, the recorded torques are
  applied and the model's q̈ integrated for a few simulation steps; q is compared with
  MuJoCo's.

The dataset holds samples at ``record_hz`` only, while the controller and the torque change
at every simulation step. Each test trajectory is therefore simulated once more by MuJoCo
(``mj_step1``/``mj_step2``, exactly as ``rollout``) from its recorded start, with its circle
and joint path re-planned from the env config (``sample_circles`` and ``plan_joint_path``,
deterministic in ``env.seed``); the re-simulation is checked against every recorded sample
(``_REPRODUCTION_ATOL``) and gives the reference at the simulation rate: states, applied
torques and the tip path.

Integration: the harness steps the model as MuJoCo's integrator steps the arm, so that MuJoCo's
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

Units: metres, seconds, radians; reported lengths in mm.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Protocol

import mujoco
import numpy as np

from pgnn.errors import ConfigError
from pgnn.sim.circles import Circle, sample_circles
from pgnn.sim.controller import ComputedTorque
from pgnn.sim.plane import Plane
from pgnn.sim.contact import ContactScratch, record_contact
from pgnn.sim.rollout import plan_joint_path, step_counts
from pgnn.sim.scene import Scene, build_scene
from pgnn.sim.spline import periodic_cubic_spline

DIVERGENCE_THRESHOLD = 0.05  # m: the tip this far from MuJoCo's tip at the same instant has diverged
OPEN_LOOP_HORIZONS = (1, 10, 100)  # simulation steps (1 ms, 10 ms = one 100 Hz sample, 100 ms)
OPEN_LOOP_STRIDE = 10  # recorded samples between open-loop start points (every 100 ms at 100 Hz)
# Re-simulation is the same computation on the same inputs (warm start off, so no hidden solver
# state): it reproduces the recorded samples to round-off, far inside this bound (rad, rad/s, m).
_REPRODUCTION_ATOL = 1e-9
TRACE_DECIMALS = 6  # tip heights in the trace rounded to 1e-6 m: far below the mm scale of figures


class Predict(Protocol):
    """A forward-dynamics model as the harness calls it, on numpy float64 arrays.

    ``q, qd, tau``: (B, 7) rad, rad/s, N m; ``u``: (B, 3) unit contact normal; ``phi``: (B,)
    contact flag; ``jc``: (B, 3, 7) contact Jacobian, m/rad; ``minv_a``: (B, 7) M⁻¹J_cᵀu;
    ``jdot_qd``: (B, 3) J̇_c q̇, m/s² (the contact quantities zero where phi = 0, as in the
    dataset) -> (B, 7) q̈, rad/s².
    """

    def __call__(
        self,
        q: np.ndarray,
        qd: np.ndarray,
        tau: np.ndarray,
        u: np.ndarray,
        phi: np.ndarray,
        *,
        jc: np.ndarray,
        minv_a: np.ndarray,
        jdot_qd: np.ndarray,
    ) -> np.ndarray: ...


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


@dataclasses.dataclass(frozen=True)
class ClosedLoopRun:
    """A model's closed-loop rollout of one reference trajectory.

    Attributes:
        index: trajectory index.
        q, qd: (N + 1, 7) the model's state at steps 0..N; NaN after a blow-up.
        tau: (N, 7) the controller's torque at steps 0..N-1, N m; NaN after a blow-up.
        tip: (N + 1, 3) tip position, m; NaN after a blow-up.
        blow_up_step: first state whose prediction or successor was non-finite, or None.
    """

    index: int
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    tip: np.ndarray
    blow_up_step: int | None


def mujoco_predictor(scene: Scene) -> Predict:
    """MuJoCo's own forward dynamics as a ``Predict``: ``qacc`` of ``mj_forward`` at (q, qd, tau).

    Contact is MuJoCo's, found from q; the contact inputs are ignored. Run through the harness,
    it reproduces MuJoCo's simulation, which is what tests/test_closed_loop.py checks.
    """
    model = scene.model
    data = mujoco.MjData(model)

    def predict(
        q: np.ndarray, qd: np.ndarray, tau: np.ndarray, u: np.ndarray, phi: np.ndarray, **contact: np.ndarray
    ) -> np.ndarray:
        out = np.empty((len(q), model.nv))
        for b in range(len(q)):
            data.qpos[:], data.qvel[:], data.ctrl[:] = q[b], qd[b], tau[b]
            mujoco.mj_forward(model, data)
            out[b] = data.qacc
        return out

    return predict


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
    model = scene.model
    h = float(model.opt.timestep)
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
    controller = _controller(scene, env_cfg)

    data = mujoco.MjData(model)
    data.qpos[:] = recorded["q_true"][0]
    data.qvel[:] = recorded["qd_true"][0]
    q, qd, tip = np.empty((n + 1, model.nq)), np.empty((n + 1, model.nv)), np.empty((n + 1, 3))
    tau = np.empty((n, model.nu))
    for k in range(n):  # rollout()'s loop, from its state at t = 0
        mujoco.mj_step1(model, data)
        q[k], qd[k], tip[k] = data.qpos, data.qvel, data.site_xpos[scene.tip_site]
        tau[k], _ = controller(model, data, q_d[k], qd_d[k], qdd_d[k])
        data.ctrl[:] = tau[k]
        mujoco.mj_step2(model, data)
    mujoco.mj_kinematics(model, data)
    q[n], qd[n], tip[n] = data.qpos, data.qvel, data.site_xpos[scene.tip_site]

    rows = np.arange(n_samples) * substeps
    for name, ours, key in (
        ("q", q, "q_true"),
        ("qd", qd, "qd_true"),
        ("tau", tau, "tau_true"),
        ("tip", tip, "tip_pos"),
    ):
        error = np.abs(ours[rows] - recorded[key]).max(axis=1)
        if not error.max() <= _REPRODUCTION_ATOL:
            j = int(np.argmax(error))
            raise ConfigError(
                f"trajectory {circle.index} of env {env_cfg.name}: simulated again from its recorded start, "
                f"{name} differs from the recorded {key} by {error[j]:.3g} at t = {float(recorded['t'][j])} s "
                f"(allowed {_REPRODUCTION_ATOL}); the data does not come from this env config (or from this "
                "MuJoCo / Menagerie version). Pass the config the dataset was generated with (meta.json 'config')."
            )
    return ReferenceTrajectory(
        index=circle.index, timestep=h, substeps=substeps, q_d=q_d, qd_d=qd_d, qdd_d=qdd_d, q=q, qd=qd, tau=tau, tip=tip
    )


def closed_loop(
    *, predict: Predict, scene: Scene, env_cfg, references: Sequence[ReferenceTrajectory]
) -> list[ClosedLoopRun]:
    """Run the model under the data generation's controller on each reference, all in lockstep.

    One ``predict`` call per simulation step takes every trajectory still running (B = their
    number). A trajectory whose prediction, or the state integrated from it, is non-finite
    stops there (its ``blow_up_step``); the others go on.

    Args:
        predict: the model (module docstring).
        scene: the env's compiled scene.
        env_cfg: the ``env`` config (controller gains, ``phi.tolerance``).
        references: from ``reference_trajectory``; each run starts at its state 0 and runs its N steps.

    Returns:
        One run per reference, in order.
    """
    model = scene.model
    h = float(model.opt.timestep)
    damping = _implicit_damping(model)
    controller = _controller(scene, env_cfg)
    tolerance = float(env_cfg.phi.tolerance)
    r_count, nv = len(references), model.nv
    lengths = np.array([ref.n_steps for ref in references])
    q = [np.full((n + 1, nv), np.nan) for n in lengths]
    qd = [np.full((n + 1, nv), np.nan) for n in lengths]
    tau = [np.full((n, nv), np.nan) for n in lengths]
    tip = [np.full((n + 1, 3), np.nan) for n in lengths]
    for r, ref in enumerate(references):
        q[r][0], qd[r][0] = ref.q[0], ref.qd[0]
    blow_up: list[int | None] = [None] * r_count
    datas = [mujoco.MjData(model) for _ in references]
    scratch = ContactScratch(model)
    mass = np.zeros((r_count, nv, nv))

    for k in range(int(lengths.max(initial=0)) + 1):
        running = [r for r in range(r_count) if blow_up[r] is None and k <= lengths[r]]
        features = _features(r_count, nv)
        for r in running:
            data = datas[r]
            _kinematics(model, data, q[r][k], qd[r][k])
            tip[r][k] = data.site_xpos[scene.tip_site]
        stepping = [r for r in running if k < lengths[r]]
        if not stepping:
            continue
        with _huge_values_allowed():
            for r in stepping:
                data, ref = datas[r], references[r]
                tau[r][k], _ = controller(model, data, ref.q_d[k], ref.qd_d[k], ref.qdd_d[k])
                record_contact(scene, data, features, r, scratch, tolerance)
                mujoco.mj_fullM(model, data, mass[r])
        rows = np.array(stepping)
        states = (np.stack([q[r][k] for r in stepping]), np.stack([qd[r][k] for r in stepping]))
        qdd = _call(predict, *states, np.stack([tau[r][k] for r in stepping]), features=features, rows=rows)
        q_next, qd_next = _integrate(*states, qdd, mass=mass[rows], damping=damping, timestep=h)
        finite = np.isfinite(q_next).all(axis=1) & np.isfinite(qd_next).all(axis=1)
        for i, r in enumerate(stepping):
            if finite[i]:
                q[r][k + 1], qd[r][k + 1] = q_next[i], qd_next[i]
            else:
                blow_up[r] = k
    return [
        ClosedLoopRun(index=ref.index, q=q[r], qd=qd[r], tau=tau[r], tip=tip[r], blow_up_step=blow_up[r])
        for r, ref in enumerate(references)
    ]


def open_loop_error(
    *,
    predict: Predict,
    scene: Scene,
    env_cfg,
    reference: ReferenceTrajectory,
    horizons: Sequence[int] = OPEN_LOOP_HORIZONS,
    stride: int = OPEN_LOOP_STRIDE,
) -> dict[int, float]:
    """RMS joint-position error of the model integrated open loop under the recorded torques.

    Start points are MuJoCo's states at every ``stride``-th recorded sample (k = 0, stride *
    substeps, ...) whose longest horizon ends within the trajectory; the same starts serve every
    horizon. From each, the recorded torque of every simulation step is applied, the contact
    inputs are taken from the model's own state, and q̈ is integrated as in ``closed_loop``.

    Args:
        predict: the model.
        scene, env_cfg: the env's scene and config.
        reference: from ``reference_trajectory``.
        horizons: simulation steps after the start at which q is compared (10 = one 100 Hz sample).
        stride: recorded samples between start points.

    Returns:
        horizon -> RMS over start points and joints of q_model - q_mujoco, rad; inf where any
        start point's prediction became non-finite.

    Raises:
        ConfigError: a horizon < 1, stride < 1, or no start point leaves room for the longest horizon.
    """
    horizons = sorted({int(n) for n in horizons})
    longest = horizons[-1] if horizons else 0
    if not horizons or horizons[0] < 1 or int(stride) < 1:
        raise ConfigError(f"open-loop horizons {list(horizons)} and stride {stride}: both must be >= 1")
    starts = np.arange(0, reference.n_steps - longest + 1, int(stride) * reference.substeps)
    if len(starts) == 0:
        raise ConfigError(
            f"open-loop horizon {longest} steps is longer than trajectory {reference.index} ({reference.n_steps} steps)"
        )
    model = scene.model
    h = float(model.opt.timestep)
    damping = _implicit_damping(model)
    tolerance = float(env_cfg.phi.tolerance)
    data = mujoco.MjData(model)
    scratch = ContactScratch(model)
    b_count, nv = len(starts), model.nv
    q, qd = reference.q[starts].copy(), reference.qd[starts].copy()
    mass = np.zeros((b_count, nv, nv))
    errors: dict[int, float] = {}
    for step in range(longest):
        features = _features(b_count, nv)
        alive = np.isfinite(q).all(axis=1) & np.isfinite(qd).all(axis=1)
        with _huge_values_allowed():
            for b in np.flatnonzero(alive):
                _kinematics(model, data, q[b], qd[b])
                record_contact(scene, data, features, b, scratch, tolerance)
                mujoco.mj_fullM(model, data, mass[b])
        qdd = np.full((b_count, nv), np.nan)
        if alive.any():
            qdd[alive] = _call(
                predict, q[alive], qd[alive], reference.tau[starts + step][alive], features=features, rows=alive
            )
        q, qd = _integrate(q, qd, qdd, mass=mass, damping=damping, timestep=h)
        if step + 1 in horizons:
            with _huge_values_allowed():
                error = q - reference.q[starts + step + 1]
                errors[step + 1] = float(np.sqrt(np.mean(error**2))) if np.isfinite(error).all() else math.inf
    return errors


def penetration(*, tip: np.ndarray, plane: Plane, timestep: float) -> tuple[float, float]:
    """How far, and for how long, the tip is below the plane's surface.

    Depth is ``max(0, -signed distance)`` where the tip projects onto the plane's face, 0 off
    it (a tip beside the box penetrates nothing); non-finite positions count as 0.

    Args:
        tip: (T, 3) tip positions at times k * timestep, m.
        plane: the contact plane.
        timestep: s between positions.

    Returns:
        Maximum depth (mm) and its time integral by the trapezoidal rule (mm s).
    """
    tip = np.asarray(tip, dtype=float)
    finite = np.isfinite(tip).all(axis=1)
    depth = np.zeros(len(tip))
    inside = finite.copy()
    inside[finite] = plane.on_face(tip[finite])
    depth[inside] = np.maximum(0.0, -plane.signed_distance(tip[inside]))
    depth_mm = depth * 1e3
    if len(depth_mm) == 0:
        return 0.0, 0.0
    integral = timestep * (depth_mm.sum() - 0.5 * (depth_mm[0] + depth_mm[-1]))
    return float(depth_mm.max()), float(integral)


def time_to_divergence(*, error: np.ndarray, timestep: float, threshold: float = DIVERGENCE_THRESHOLD) -> float | None:
    """First time the tip error reaches ``threshold`` (a non-finite error counts as reached), or None.

    Args:
        error: (T,) tip distance from MuJoCo's tip at times k * timestep, m.
        timestep: s.
        threshold: m.
    """
    off = ~(np.asarray(error) < threshold)  # NaN compares False: a blown-up state is off the path
    return float(np.argmax(off) * timestep) if off.any() else None


def closed_loop_metrics(
    *,
    run: ClosedLoopRun,
    reference: ReferenceTrajectory,
    plane: Plane,
    threshold: float = DIVERGENCE_THRESHOLD,
) -> dict:
    """Scores of one closed-loop run against MuJoCo's trajectory (JSON-friendly).

    Returns:
        ``tracking_rms_mm``: RMS over states 0..N of the tip's distance from MuJoCo's tip at the
        same instant (None if the model blew up); ``tracking_max_mm`` likewise;
        ``penetration_max_mm``, ``penetration_integral_mm_s`` (``penetration``, over the states
        until divergence: after it the tip is elsewhere, and a model whose tip flew off the plane
        would score no penetration) and the same for MuJoCo's run over the same window
        (``reference_*``); ``diverged`` and
        ``time_to_divergence_s`` (the tip 5 cm (``threshold``) off MuJoCo's tip, or a blow-up;
        None if never); ``blew_up`` and ``blow_up_time_s``.
    """
    h = reference.timestep
    error = np.linalg.norm(run.tip - reference.tip, axis=1)
    blew_up = run.blow_up_step is not None
    if blew_up:
        error[run.blow_up_step + 1 :] = np.nan
    divergence = time_to_divergence(error=error, timestep=h, threshold=threshold)
    window = len(run.tip) if divergence is None else min(round(divergence / h) + 1, len(run.tip))
    depth_max, depth_integral = penetration(tip=run.tip[:window], plane=plane, timestep=h)
    ref_max, ref_integral = penetration(tip=reference.tip[:window], plane=plane, timestep=h)
    return {
        "index": int(run.index),
        "duration_s": reference.n_steps * h,
        "tracking_rms_mm": None if blew_up else float(np.sqrt(np.mean(error**2)) * 1e3),
        "tracking_max_mm": None if blew_up else float(error.max() * 1e3),
        "penetration_max_mm": depth_max,
        "penetration_integral_mm_s": depth_integral,
        "reference_penetration_max_mm": ref_max,
        "reference_penetration_integral_mm_s": ref_integral,
        "diverged": divergence is not None,
        "time_to_divergence_s": divergence,
        "blew_up": blew_up,
        "blow_up_time_s": None if not blew_up else run.blow_up_step * h,
    }


def height_trace(*, run: ClosedLoopRun, reference: ReferenceTrajectory, plane: Plane) -> dict[str, list]:
    """MuJoCo's and the model's tip heights over the plane at the dataset's sample rate, for figures (JSON-friendly).

    Returns:
        ``t_s``: the times of states 0, substeps, ..., N (the recorded samples' times, and the end), s;
        ``reference_height_m`` and ``model_height_m``: the tips' signed distances to the plane's
        surface there (``Plane.signed_distance``: m, negative below it), rounded to ``TRACE_DECIMALS``;
        None where the model had blown up.
    """
    rows = np.arange(0, len(reference.tip), reference.substeps)

    def heights(tip: np.ndarray) -> list[float | None]:
        with _huge_values_allowed():
            distance = plane.signed_distance(tip[rows])
        return [round(float(d), TRACE_DECIMALS) if math.isfinite(d) else None for d in distance]

    return {
        "t_s": [round(float(k * reference.timestep), 9) for k in rows],
        "reference_height_m": heights(reference.tip),
        "model_height_m": heights(run.tip),
    }


def evaluate_model(
    *,
    predict: Predict,
    env_cfg,
    arrays: Mapping[str, np.ndarray],
    trajectories: Sequence[int],
    scene: Scene | None = None,
    horizons: Sequence[int] = OPEN_LOOP_HORIZONS,
    stride: int = OPEN_LOOP_STRIDE,
    threshold: float = DIVERGENCE_THRESHOLD,
) -> dict:
    """Closed- and open-loop scores of a model on some trajectories of an env, as a JSON-friendly dict.

    Args:
        predict: the model (module docstring).
        env_cfg: the ``env`` config the data was generated with.
        arrays: the env's dataset arrays (``Dataset.arrays``: ``SAMPLE_FIELDS``, all trajectories).
        trajectories: indices to evaluate (e.g. ``split_trajectories(...).test``).
        scene: the compiled scene; built from ``env_cfg`` when None.
        horizons, stride: open-loop settings (``open_loop_error``).
        threshold: divergence distance, m.

    Returns:
        ``{"env", "settings", "trajectories": [per trajectory: closed_loop_metrics,
        "open_loop_q_rms_rad": {horizon: rad} and "trace": height_trace], "mean": {...}}``. ``mean`` averages each
        metric over the trajectories where it is defined (not None): ``tracking_*`` over those
        that did not blow up, ``time_to_divergence_s`` over those that diverged; it adds
        ``diverged_fraction`` and ``blew_up_fraction``. Non-finite numbers are None.

    Raises:
        ConfigError: an index not in the data, or data that this env config does not reproduce.
    """
    scene = scene if scene is not None else build_scene(env_cfg)
    circles = sample_circles(
        env_cfg.circle, plane=scene.plane, n_trajectories=int(env_cfg.n_trajectories), seed=int(env_cfg.seed)
    )
    present = set(np.unique(arrays["traj"]).tolist())
    references = []
    for i in trajectories:
        if int(i) not in present or not 0 <= int(i) < len(circles):
            raise ConfigError(f"trajectory {i} is not in the data of env {env_cfg.name} (it has {sorted(present)})")
        rows = np.flatnonzero(arrays["traj"] == int(i))
        rows = rows[np.argsort(arrays["t"][rows], kind="stable")]
        recorded = {k: np.asarray(v)[rows] for k, v in arrays.items()}
        references.append(reference_trajectory(scene=scene, env_cfg=env_cfg, circle=circles[int(i)], recorded=recorded))
    runs = closed_loop(predict=predict, scene=scene, env_cfg=env_cfg, references=references)
    per_traj = []
    for run, ref in zip(runs, references, strict=True):
        metrics = closed_loop_metrics(run=run, reference=ref, plane=scene.plane, threshold=threshold)
        errors = open_loop_error(
            predict=predict, scene=scene, env_cfg=env_cfg, reference=ref, horizons=horizons, stride=stride
        )
        metrics["open_loop_q_rms_rad"] = {str(n): _json_float(e) for n, e in errors.items()}
        metrics["trace"] = height_trace(run=run, reference=ref, plane=scene.plane)
        per_traj.append(metrics)
    return {
        "env": str(env_cfg.name),
        "settings": {
            "timestep_s": float(scene.model.opt.timestep),
            "integrator": _INTEGRATOR_NAMES[int(scene.model.opt.integrator)],
            "divergence_threshold_mm": threshold * 1e3,
            "open_loop_horizons_steps": sorted({int(n) for n in horizons}),
            "open_loop_stride_samples": int(stride),
        },
        "trajectories": per_traj,
        "mean": _means(per_traj),
    }


# ---- internals --------------------------------------------------------------------------------

_INTEGRATOR_NAMES = {
    int(mujoco.mjtIntegrator.mjINT_EULER): "euler",
    int(mujoco.mjtIntegrator.mjINT_IMPLICIT): "implicit",
    int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST): "implicitfast",
    int(mujoco.mjtIntegrator.mjINT_RK4): "rk4",
}


def _controller(scene: Scene, env_cfg) -> ComputedTorque:
    return ComputedTorque(
        kp=float(env_cfg.controller.kp), kd=float(env_cfg.controller.kd), torque_limits=scene.torque_limits
    )


def _implicit_damping(model: mujoco.MjModel) -> np.ndarray:
    """(nv,) the velocity-force derivative MuJoCo's integrator treats implicitly: -diag of it, N m s/rad.

    Raises:
        ConfigError: an integrator (or force) this harness does not reproduce.
    """
    integrator = int(model.opt.integrator)
    name = _INTEGRATOR_NAMES.get(integrator, str(integrator))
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


def _huge_values_allowed() -> np.errstate:
    """A diverging model's state may be finite but huge: overflow there is a result, reported, not a warning."""
    return np.errstate(over="ignore", invalid="ignore")


def _kinematics(model: mujoco.MjModel, data: mujoco.MjData, q: np.ndarray, qd: np.ndarray) -> None:
    """Everything position- and velocity-dependent at (q, qd): what mj_step1 leaves for the controller."""
    data.qpos[:], data.qvel[:] = q, qd
    mujoco.mj_fwdPosition(model, data)
    mujoco.mj_fwdVelocity(model, data)


def _features(rows: int, nv: int) -> dict[str, np.ndarray]:
    """Zeroed buffers that ``record_contact`` fills row by row (it writes only what is in contact)."""
    return {
        "tip_pos": np.zeros((rows, 3)),
        "u": np.zeros((rows, 3)),
        "phi": np.zeros(rows),
        "jc": np.zeros((rows, 3, nv)),
        "jdot_qd": np.zeros((rows, 3)),
        "minv_a": np.zeros((rows, nv)),
    }


def _call(predict: Predict, q, qd, tau, *, features: dict[str, np.ndarray], rows: np.ndarray) -> np.ndarray:
    """``predict`` on (B, 7) states and torques, with the contact inputs of ``features``' ``rows`` (B of them)."""
    u, phi, jc, minv_a, jdot_qd = (features[k][rows] for k in ("u", "phi", "jc", "minv_a", "jdot_qd"))
    qdd = np.asarray(predict(q, qd, tau, u, phi, jc=jc, minv_a=minv_a, jdot_qd=jdot_qd), dtype=float)
    if qdd.shape != q.shape:
        raise ValueError(f"predict returned shape {qdd.shape}; expected {q.shape} (B, 7) joint accelerations")
    return qdd


def _integrate(
    q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, *, mass: np.ndarray, damping: np.ndarray, timestep: float
) -> tuple[np.ndarray, np.ndarray]:
    """One step as MuJoCo takes it (module docstring): (B, 7) q, qd, qdd; (B, 7, 7) M; (7,) D."""
    with _huge_values_allowed():  # a blown-up model is detected from the result, not from warnings
        finite = np.isfinite(qdd).all(axis=1)
        accel = np.full_like(qdd, np.nan)
        if finite.any():
            lhs = mass[finite] + timestep * np.diag(damping)
            rhs = np.einsum("bij,bj->bi", mass[finite], qdd[finite])
            accel[finite] = np.linalg.solve(lhs, rhs[..., None])[..., 0]
        qd_next = qd + timestep * accel
        q_next = q + timestep * qd_next
    return q_next, qd_next


def _json_float(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


# The per-trajectory metrics averaged over the trajectories where they are defined.
MEAN_KEYS = (
    "tracking_rms_mm",
    "tracking_max_mm",
    "penetration_max_mm",
    "penetration_integral_mm_s",
    "reference_penetration_max_mm",
    "reference_penetration_integral_mm_s",
    "time_to_divergence_s",
)


def _means(per_traj: list[dict]) -> dict:
    def mean(values: list) -> float | None:
        defined = [v for v in values if v is not None and math.isfinite(v)]
        return float(np.mean(defined)) if defined else None

    out = {k: mean([m[k] for m in per_traj]) for k in MEAN_KEYS}
    out["diverged_fraction"] = mean([float(m["diverged"]) for m in per_traj])
    out["blew_up_fraction"] = mean([float(m["blew_up"]) for m in per_traj])
    horizons = per_traj[0]["open_loop_q_rms_rad"] if per_traj else {}
    out["open_loop_q_rms_rad"] = {n: mean([m["open_loop_q_rms_rad"][n] for m in per_traj]) for n in horizons}
    return {k: (_json_float(v) if isinstance(v, float) else v) for k, v in out.items()}
