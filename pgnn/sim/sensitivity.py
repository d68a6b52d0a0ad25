"""MuJoCo's own closed loop with physics wrong by a known amount: which model errors does a cell tolerate?

A learned model's rollout diverges or tracks; whether a small error of a given kind suffices to make
it diverge is a property of the cell (regime, plane, controller, trajectories), not of the model.
This module measures it with MuJoCo itself as the model: its forward dynamics, contact included,
perturbed in one of three ways, run through the same harness and scores as every model
(``pgnn.sim.evaluation``):

- ``friction``: every geom's sliding friction coefficient times ``1 + size`` (``size = -1``:
  frictionless). The plane has priority in the contact (``pgnn.sim.scene``), so the contact's μ is
  the plane's times ``1 + size``; torsional and rolling friction are left as they are. No effect in a
  frictionless regime (``plane.condim`` 1, as ``smooth``).
- ``inertia``: every body's mass, rotational inertia and centre of mass perturbed by the relative
  error ``size``, seeded (``pgnn.sim.prior.perturbed_model``: the structured models'
  ``model.prior.error``, here with MuJoCo's contact kept).
- ``noise``: white Gaussian noise added to q̈ at every simulation step, of standard deviation
  ``size`` times each joint's q̈ standard deviation in the data, seeded.

Size 0 of any kind is MuJoCo's model exactly: its rollout reproduces MuJoCo's simulation (tracking
0), which tests/test_sensitivity.py checks.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Mapping, Sequence

import mujoco
import numpy as np

from pgnn.sim.evaluation import evaluate_model, references_of
from pgnn.sim.harness import Predict, mujoco_qacc
from pgnn.sim.prior import perturbed_model
from pgnn.sim.scene import Scene

KINDS = ("friction", "inertia", "noise")
NOISE_STREAM = 11  # seeds the q̈ noise apart from every other stream drawn from a seed


@dataclasses.dataclass(frozen=True)
class Perturbation:
    """One wrong MuJoCo: ``kind`` (``KINDS``), ``size`` (relative) and ``seed`` (for the seeded kinds)."""

    kind: str
    size: float
    seed: int = 0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"perturbation kind {self.kind!r}: must be one of {', '.join(KINDS)}")
        size = float(self.size)
        low = -1.0 if self.kind == "friction" else 0.0
        if not (np.isfinite(size) and size >= low) or (self.kind == "inertia" and size >= 1.0):
            bound = "[-1, inf)" if self.kind == "friction" else "[0, 1)" if self.kind == "inertia" else "[0, inf)"
            raise ValueError(f"{self.kind} perturbation of size {self.size}: must be in {bound}")


def perturbations(
    *, friction: Sequence[float] = (), inertia: Sequence[float] = (), noise: Sequence[float] = (), seeds=(0,)
) -> list[Perturbation]:
    """The grid: each friction size once (it draws nothing), each inertia and noise size once per seed."""
    grid = [Perturbation("friction", float(s)) for s in friction]
    for kind, sizes in (("inertia", inertia), ("noise", noise)):
        grid += [Perturbation(kind, float(s), int(seed)) for s in sizes for seed in seeds]
    return grid


def perturbed_physics(model: mujoco.MjModel, perturbation: Perturbation) -> mujoco.MjModel:
    """A copy of ``model`` with the perturbation's physics (``noise``: an exact copy; the noise is the predictor's)."""
    if perturbation.kind == "inertia":
        return perturbed_model(model, error=perturbation.size, seed=perturbation.seed)
    out = copy.copy(model)  # an independent copy
    if perturbation.kind == "friction":
        out.geom_friction[:, 0] = model.geom_friction[:, 0] * (1.0 + perturbation.size)
    return out


def perturbed_predictor(scene: Scene, perturbation: Perturbation, *, qdd_std: np.ndarray) -> Predict:
    """MuJoCo's forward dynamics (``mj_forward``'s ``qacc``, contact from q) of the perturbed physics.

    Args:
        scene: The compiled scene (left unchanged).
        perturbation: What is wrong.
        qdd_std: (7,) each joint's q̈ standard deviation, rad/s² (the noise's scale).
    """
    model = perturbed_physics(scene.model, perturbation)
    data = mujoco.MjData(model)
    std = perturbation.size * np.asarray(qdd_std, dtype=np.float64) if perturbation.kind == "noise" else None
    rng = np.random.default_rng([perturbation.seed, NOISE_STREAM])

    def predict(
        q: np.ndarray, qd: np.ndarray, tau: np.ndarray, u: np.ndarray, phi: np.ndarray, **contact: np.ndarray
    ) -> np.ndarray:
        qdd = mujoco_qacc(model, data, q, qd, tau)
        if std is not None and perturbation.size > 0:
            qdd += rng.standard_normal(qdd.shape) * std
        return qdd

    return predict


def sensitivity(
    *,
    env_cfg,
    arrays: Mapping[str, np.ndarray],
    trajectories: Sequence[int],
    grid: Sequence[Perturbation],
    scene: Scene,
) -> list[dict]:
    """Each perturbation's closed-loop scores on the trajectories (``evaluate_model``), in the grid's order.

    Returns:
        Per perturbation ``{"kind", "size", "seed", "mean": evaluate_model's mean, "trajectories": [per
        trajectory: index, diverged, tracking_rms_mm, depth_beyond_mujoco_mm]}``; the depth is
        ``penetration_max_mm − reference_penetration_max_mm``, None where the rollout blew up.
    """
    qdd_std = np.asarray(arrays["qdd"], dtype=np.float64).std(axis=0)
    references = references_of(scene=scene, env_cfg=env_cfg, arrays=arrays, trajectories=trajectories)  # once
    out = []
    for p in grid:
        predict = perturbed_predictor(scene, p, qdd_std=qdd_std)
        report = evaluate_model(
            predict=predict,
            env_cfg=env_cfg,
            arrays=arrays,
            trajectories=trajectories,
            scene=scene,
            references=references,
            horizons=(1,),
        )
        per = [
            {
                "index": t["index"],
                "diverged": t["diverged"],
                "tracking_rms_mm": t["tracking_rms_mm"],
                "depth_beyond_mujoco_mm": _difference(t["penetration_max_mm"], t["reference_penetration_max_mm"]),
            }
            for t in report["trajectories"]
        ]
        out.append({**dataclasses.asdict(p), "mean": report["mean"], "trajectories": per})
    return out


def _difference(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None else float(a) - float(b)
