"""Closed-loop and open-loop rollouts of a learned forward-dynamics model in place of MuJoCo's.

A model is a ``Predict``: ``predict(q, qd, tau, u, phi, *, jc, minv_a, jdot_qd) -> qdd`` on
numpy float64 arrays in physical units, the inputs in ``pgnn.data``'s order and, keyword-only,
the contact geometry a projected model projects with (``DynamicsModule.predict``; other models
ignore it). It replaces MuJoCo's forward dynamics and nothing else:

- Closed loop: from a reference trajectory's state at t = 0 (``pgnn.sim.reference``), the data
  generation's computed-torque controller (``ComputedTorque``, same gains, same reference)
  computes τ from the model's own state at every simulation step (never dithered: where the data
  were excited, the reference is MuJoCo under the controller alone); u, φ, J_c, M⁻¹J_cᵀu and
  J̇_c q̇ come from MuJoCo's kinematics, mass matrix and collision detection at that state,
  defined exactly as in the dataset (``pgnn.sim.contact``, ``env.phi.tolerance`` included); the
  model's q̈ is integrated at ``env.sim.timestep`` as MuJoCo's integrator would
  (``pgnn.sim.integration``).
- Open loop: from the reference's states every ``stride`` samples, the recorded torques are
  applied and the model's q̈ integrated for a few simulation steps; q is compared with
  MuJoCo's.

Units: metres, seconds, radians.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Protocol

import mujoco
import numpy as np

from pgnn.errors import ConfigError
from pgnn.sim.contact import ContactScratch, contact_buffers, record_contact
from pgnn.sim.controller import ComputedTorque
from pgnn.sim.integration import huge_values_allowed, implicit_damping, integrate
from pgnn.sim.reference import ReferenceTrajectory
from pgnn.sim.scene import Scene

OPEN_LOOP_HORIZONS = (1, 10, 100)  # simulation steps (1 ms, 10 ms = one 100 Hz sample, 100 ms)
OPEN_LOOP_STRIDE = 10  # recorded samples between open-loop start points (every 100 ms at 100 Hz)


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
        return mujoco_qacc(model, data, q, qd, tau)

    return predict


def mujoco_qacc(model: mujoco.MjModel, data: mujoco.MjData, q: np.ndarray, qd: np.ndarray, tau: np.ndarray):
    """``qacc`` of ``mj_forward`` in ``data`` at each (q, q̇, ctrl = τ): (B, nv) each -> (B, nv) rad/s²."""
    out = np.empty((len(q), model.nv))
    for b in range(len(q)):
        data.qpos[:], data.qvel[:], data.ctrl[:] = q[b], qd[b], tau[b]
        mujoco.mj_forward(model, data)
        out[b] = data.qacc
    return out


class RowCall(Protocol):
    """What the row loops call once per simulation step: ``(q, qd, tau, features, rows) -> qdd``.

    ``q, qd, tau``: (B, 7) the rows being stepped; ``features``: the contact buffers of every row
    (``contact_buffers``); ``rows``: (B,) their row indices, ascending.
    """

    def __call__(
        self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, features: dict[str, np.ndarray], rows: np.ndarray
    ) -> np.ndarray: ...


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
    return closed_loop_rows(call=predict_rows(predict), scene=scene, env_cfg=env_cfg, references=references)


def predict_rows(predict: Predict) -> RowCall:
    """``predict`` as a ``RowCall``: the contact inputs of the rows being stepped, the shape checked."""

    def call(q, qd, tau, features: dict[str, np.ndarray], rows: np.ndarray) -> np.ndarray:
        return _call(predict, q, qd, tau, features=features, rows=rows)

    return call


def closed_loop_rows(
    *, call: RowCall, scene: Scene, env_cfg, references: Sequence[ReferenceTrajectory]
) -> list[ClosedLoopRun]:
    """``closed_loop`` with one row per reference (a reference may be given several times, one row each)
    and ``call`` in place of the model: what ``pgnn.sim.lockstep`` runs many models with."""
    model = scene.model
    stepping_rules = _Stepping(scene, env_cfg)
    controller = ComputedTorque.from_config(env_cfg.controller, torque_limits=scene.torque_limits)
    runs = _Lockstep(references, model.nv)
    datas = [mujoco.MjData(model) for _ in references]
    mass = np.zeros((len(references), model.nv, model.nv))
    for k in range(int(runs.lengths.max(initial=0)) + 1):
        running = runs.running(k)
        features = contact_buffers(len(references), model.nv)
        for r in running:
            _kinematics(model, datas[r], runs.q[r][k], runs.qd[r][k])
            runs.tip[r][k] = datas[r].site_xpos[scene.tip_site]
        stepping = [r for r in running if k < runs.lengths[r]]
        if not stepping:
            continue
        rows = np.array(stepping)
        states = (np.stack([runs.q[r][k] for r in stepping]), np.stack([runs.qd[r][k] for r in stepping]))
        tau = np.empty_like(states[0])
        with huge_values_allowed():
            controller.torques_into(tau, model, [datas[r] for r in stepping], *states, *runs.desired(k, rows))
            for r in stepping:
                stepping_rules.contact_and_mass(datas[r], features, r, mass[r])
        qdd = call(*states, tau, features, rows)
        runs.store(k, stepping, tau, *stepping_rules.integrate(*states, qdd, mass=mass[rows]))
    return runs.finished(references)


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
    horizons, starts = open_loop_starts(reference, horizons, stride)
    start = OpenLoopStart.of(reference, starts, horizons[-1])
    return open_loop_rows(call=predict_rows(predict), scene=scene, env_cfg=env_cfg, start=start, horizons=horizons)[0]


@dataclasses.dataclass(frozen=True)
class OpenLoopStart:
    """The rows of open-loop runs: start states, the torques applied and MuJoCo's q after each step.

    Attributes:
        q, qd: (B, 7) start states; tau: (H, B, 7) the torque of each step; q_true: (H, B, 7) MuJoCo's q
        after each step; groups: consecutive row ranges scored together (one RMS each).
    """

    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    q_true: np.ndarray
    groups: tuple[slice, ...]

    @classmethod
    def of(cls, reference: ReferenceTrajectory, starts: np.ndarray, longest: int) -> OpenLoopStart:
        """The rows of ``reference``'s ``starts`` (``open_loop_starts``) for ``longest`` steps, one group."""
        steps = starts[None, :] + np.arange(longest)[:, None]
        return cls(
            q=reference.q[starts].copy(),
            qd=reference.qd[starts].copy(),
            tau=reference.tau[steps],
            q_true=reference.q[steps + 1],
            groups=(slice(0, len(starts)),),
        )

    @classmethod
    def concatenate(cls, parts: Sequence[OpenLoopStart]) -> OpenLoopStart:
        """The rows of every part, one after the other; each part's groups kept (shifted)."""
        offsets = np.cumsum([0, *(len(p.q) for p in parts)])
        groups = tuple(
            slice(g.start + int(o), g.stop + int(o)) for p, o in zip(parts, offsets, strict=False) for g in p.groups
        )
        cat = {f: np.concatenate([getattr(p, f) for p in parts], axis=0) for f in ("q", "qd")}
        steps = {f: np.concatenate([getattr(p, f) for p in parts], axis=1) for f in ("tau", "q_true")}
        return cls(**cat, **steps, groups=groups)


def open_loop_rows(
    *, call: RowCall, scene: Scene, env_cfg, start: OpenLoopStart, horizons: Sequence[int]
) -> list[dict[int, float]]:
    """``open_loop_error`` of the rows of ``start`` with ``call`` in place of the model: one dict per group."""
    model = scene.model
    stepping_rules = _Stepping(scene, env_cfg)
    data = mujoco.MjData(model)
    b_count, nv = len(start.q), model.nv
    q, qd = start.q.copy(), start.qd.copy()
    mass = np.zeros((b_count, nv, nv))
    errors: list[dict[int, float]] = [{} for _ in start.groups]
    for step in range(max(horizons)):
        features = contact_buffers(b_count, nv)
        alive = np.isfinite(q).all(axis=1) & np.isfinite(qd).all(axis=1)
        with huge_values_allowed():
            for b in np.flatnonzero(alive):
                _kinematics(model, data, q[b], qd[b])
                stepping_rules.contact_and_mass(data, features, b, mass[b])
        qdd = np.full((b_count, nv), np.nan)
        if alive.any():
            qdd[alive] = call(q[alive], qd[alive], start.tau[step][alive], features, np.flatnonzero(alive))
        q, qd = stepping_rules.integrate(q, qd, qdd, mass=mass)
        if step + 1 in horizons:
            for group, out in zip(start.groups, errors, strict=True):
                out[step + 1] = _rms_error(q[group], start.q_true[step][group])
    return errors


# ---- internals --------------------------------------------------------------------------------


class _Stepping:
    """What both loops share: the contact features and M at a model's state, and the integration step."""

    def __init__(self, scene: Scene, env_cfg) -> None:
        self.scene = scene
        self.timestep = float(scene.model.opt.timestep)
        self.damping = implicit_damping(scene.model)
        self.tolerance = float(env_cfg.phi.tolerance)
        self.scratch = ContactScratch(scene.model)

    def contact_and_mass(self, data: mujoco.MjData, features: dict, row: int, mass: np.ndarray) -> None:
        """Row ``row`` of ``features`` and the (nv, nv) ``mass`` at the state in ``data`` (after ``_kinematics``)."""
        record_contact(self.scene, data, features, row, self.scratch, self.tolerance)
        mujoco.mj_fullM(self.scene.model, data, mass)

    def integrate(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, *, mass: np.ndarray):
        return integrate(q, qd, qdd, mass=mass, damping=self.damping, timestep=self.timestep)


class _Lockstep:
    """The closed-loop runs' states, stepped together (NaN until reached, and after a blow-up), and their references."""

    def __init__(self, references: Sequence[ReferenceTrajectory], nv: int) -> None:
        self.lengths = np.array([ref.n_steps for ref in references])
        self.q = [np.full((n + 1, nv), np.nan) for n in self.lengths]
        self.qd = [np.full((n + 1, nv), np.nan) for n in self.lengths]
        self.tau = [np.full((n, nv), np.nan) for n in self.lengths]
        self.tip = [np.full((n + 1, 3), np.nan) for n in self.lengths]
        for r, ref in enumerate(references):
            self.q[r][0], self.qd[r][0] = ref.q[0], ref.qd[0]
        self.blow_up: list[int | None] = [None] * len(references)
        # the controller's references (q_d, q̇_d, q̈_d), each distinct one once (NaN past its end), and each row's
        position: dict[int, int] = {}
        self.reference_of = np.array([position.setdefault(id(ref), len(position)) for ref in references], dtype=int)
        distinct = list({id(ref): ref for ref in references}.values())
        self.reference = tuple(np.full((len(distinct), max(self.lengths, default=0), nv), np.nan) for _ in range(3))
        for i, ref in enumerate(distinct):
            for array, values in zip(self.reference, (ref.q_d, ref.qd_d, ref.qdd_d), strict=True):
                array[i, : ref.n_steps] = values

    def running(self, k: int) -> list[int]:
        """The runs that have state ``k``."""
        return [r for r in range(len(self.lengths)) if self.blow_up[r] is None and k <= self.lengths[r]]

    def desired(self, k: int, rows: np.ndarray) -> tuple[np.ndarray, ...]:
        """(B, nv) q_d, q̇_d, q̈_d of ``rows`` at step ``k``: one gather for all rows."""
        return tuple(array[self.reference_of[rows], k] for array in self.reference)

    def store(self, k: int, stepping: list[int], tau: np.ndarray, q_next: np.ndarray, qd_next: np.ndarray) -> None:
        """Step k's torque and state k + 1 of the ``stepping`` runs; a run whose state is non-finite blew up at k."""
        finite = np.isfinite(q_next).all(axis=1) & np.isfinite(qd_next).all(axis=1)
        for i, r in enumerate(stepping):
            self.tau[r][k] = tau[i]
            if finite[i]:
                self.q[r][k + 1], self.qd[r][k + 1] = q_next[i], qd_next[i]
            else:
                self.blow_up[r] = k

    def finished(self, references: Sequence[ReferenceTrajectory]) -> list[ClosedLoopRun]:
        """One run per reference, in order."""
        return [
            ClosedLoopRun(index=ref.index, q=q, qd=qd, tau=tau, tip=tip, blow_up_step=blow_up)
            for ref, q, qd, tau, tip, blow_up in zip(
                references, self.q, self.qd, self.tau, self.tip, self.blow_up, strict=True
            )
        ]


def open_loop_starts(
    reference: ReferenceTrajectory, horizons: Sequence[int], stride: int
) -> tuple[list[int], np.ndarray]:
    """The sorted distinct horizons and the start steps (``open_loop_error``); ConfigError if there are none."""
    horizons = sorted({int(n) for n in horizons})
    longest = horizons[-1] if horizons else 0
    if not horizons or horizons[0] < 1 or int(stride) < 1:
        raise ConfigError(f"open-loop horizons {list(horizons)} and stride {stride}: both must be >= 1")
    starts = np.arange(0, reference.n_steps - longest + 1, int(stride) * reference.substeps)
    if len(starts) == 0:
        raise ConfigError(
            f"open-loop horizon {longest} steps is longer than trajectory {reference.index} ({reference.n_steps} steps)"
        )
    return horizons, starts


def _rms_error(q: np.ndarray, q_mujoco: np.ndarray) -> float:
    """RMS of q - q_mujoco over start points and joints, rad; inf where any is non-finite."""
    with huge_values_allowed():
        error = q - q_mujoco
        return float(np.sqrt(np.mean(error**2))) if np.isfinite(error).all() else math.inf


def _kinematics(model: mujoco.MjModel, data: mujoco.MjData, q: np.ndarray, qd: np.ndarray) -> None:
    """Everything position- and velocity-dependent at (q, qd): what mj_step1 leaves for the controller."""
    data.qpos[:], data.qvel[:] = q, qd
    mujoco.mj_fwdPosition(model, data)
    mujoco.mj_fwdVelocity(model, data)


def _call(predict: Predict, q, qd, tau, *, features: dict[str, np.ndarray], rows: np.ndarray) -> np.ndarray:
    """``predict`` on (B, 7) states and torques, with the contact inputs of ``features``' ``rows`` (B of them)."""
    u, phi, jc, minv_a, jdot_qd = (features[k][rows] for k in ("u", "phi", "jc", "minv_a", "jdot_qd"))
    qdd = np.asarray(predict(q, qd, tau, u, phi, jc=jc, minv_a=minv_a, jdot_qd=jdot_qd), dtype=float)
    if qdd.shape != q.shape:
        raise ValueError(f"predict returned shape {qdd.shape}; expected {q.shape} (B, 7) joint accelerations")
    return qdd
