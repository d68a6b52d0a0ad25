"""Scores of a closed-loop run against MuJoCo's: tracking, penetration, divergence, the tip-height trace, the means.

Units: metres and seconds in, lengths reported in mm; every score JSON-friendly (None where undefined).
"""

from __future__ import annotations

import math

import numpy as np

from pgnn.results import json_safe
from pgnn.sim.harness import ClosedLoopRun
from pgnn.sim.integration import huge_values_allowed
from pgnn.sim.plane import Plane
from pgnn.sim.reference import ReferenceTrajectory

DIVERGENCE_THRESHOLD = 0.05  # m: the tip this far from MuJoCo's tip at the same instant has diverged
TRACE_DECIMALS = 6  # tip heights in the trace rounded to 1e-6 m: far below the mm scale of figures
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
        with huge_values_allowed():
            distance = plane.signed_distance(tip[rows])
        return [round(float(d), TRACE_DECIMALS) if math.isfinite(d) else None for d in distance]

    return {
        "t_s": [round(float(k * reference.timestep), 9) for k in rows],
        "reference_height_m": heights(reference.tip),
        "model_height_m": heights(run.tip),
    }


def mean_scores(per_traj: list[dict]) -> dict:
    """Each of ``MEAN_KEYS`` and the open-loop errors averaged over the trajectories where defined (not None),
    with ``diverged_fraction`` and ``blew_up_fraction``; None where no trajectory defines it."""

    def mean(values: list) -> float | None:
        defined = [v for v in values if v is not None and math.isfinite(v)]
        return float(np.mean(defined)) if defined else None

    out = {k: mean([m[k] for m in per_traj]) for k in MEAN_KEYS}
    out["diverged_fraction"] = mean([float(m["diverged"]) for m in per_traj])
    out["blew_up_fraction"] = mean([float(m["blew_up"]) for m in per_traj])
    horizons = per_traj[0]["open_loop_q_rms_rad"] if per_traj else {}
    out["open_loop_q_rms_rad"] = {n: mean([m["open_loop_q_rms_rad"][n] for m in per_traj]) for n in horizons}
    return {k: (json_safe(v) if isinstance(v, float) else v) for k, v in out.items()}
