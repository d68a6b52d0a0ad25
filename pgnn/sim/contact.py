"""The contact features of a state: the tip position, contact flag φ, normal u, contact Jacobian J_c,
J̇_c q̇ and M⁻¹J_cᵀu, as the dataset records them and the closed-loop harness gives them to a model.

Contact flag: φ = 1 while MuJoCo has a tip-plane contact, or, with ``env.phi.tolerance`` > 0, while
the tip is within that distance of the surface (``mj_geomDistance``, which only reads the state:
the physics does not change). Such a near-contact state gets the normal, Jacobian and J̇q̇ of the
point midway between the tip and the surface, as a MuJoCo contact would. Without contact the
features other than the tip position are left as they are (zero in fresh buffers).
"""

from __future__ import annotations

import mujoco
import numpy as np

from pgnn.sim.scene import Scene


class ContactScratch:
    """Buffers ``record_contact`` reuses from one state to the next."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.jacp = np.zeros((3, model.nv))
        self.jdot = np.zeros((3, model.nv))
        self.fromto = np.zeros(6)
        self.minv_a = np.zeros((1, model.nv))


def contact_buffers(rows: int, nv: int) -> dict[str, np.ndarray]:
    """Zeroed buffers for the features of ``rows`` states, which ``record_contact`` fills row by row."""
    return {
        "tip_pos": np.zeros((rows, 3)),
        "u": np.zeros((rows, 3)),
        "phi": np.zeros(rows),
        "jc": np.zeros((rows, 3, nv)),
        "jdot_qd": np.zeros((rows, 3)),
        "minv_a": np.zeros((rows, nv)),
    }


def record_contact(
    scene: Scene, data: mujoco.MjData, out: dict[str, np.ndarray], j: int, scratch: ContactScratch, tolerance: float
) -> None:
    """Write the contact features of the state in ``data`` into row ``j`` of ``out``.

    Args:
        scene: the compiled scene.
        data: a state after ``mj_fwdPosition`` and ``mj_fwdVelocity`` (as after ``mj_step1``).
        out: arrays with the keys of ``contact_buffers`` (or more), leading dimension = rows;
            only the features of a state in contact are written besides ``tip_pos``.
        j: the row.
        scratch: reused buffers.
        tolerance: ``env.phi.tolerance``, m.
    """
    model = scene.model
    out["tip_pos"][j] = data.site_xpos[scene.tip_site]
    point = None
    # by index: ending an iteration over data.contact raises inside the bindings, ~65 us per call without contact
    # (each attribute of a contact is a fresh binding call: the geom pair is read once)
    for i in range(data.ncon):
        c = data.contact[i]
        g0, g1 = c.geom.tolist()
        if {g0, g1} != {scene.tip_geom, scene.plane_geom}:
            continue
        normal = c.frame[:3]  # MuJoCo: points from geom[0] to geom[1]
        out["u"][j] = normal if g0 == scene.plane_geom else -normal
        point = c.pos.copy()
        break
    if point is None and tolerance > 0:
        distance = mujoco.mj_geomDistance(model, data, scene.plane_geom, scene.tip_geom, tolerance, scratch.fromto)
        if distance < tolerance:  # near contact: the point MuJoCo would use, midway between the surfaces
            out["u"][j] = scene.plane.normal
            point = 0.5 * (scratch.fromto[:3] + scratch.fromto[3:])
    if point is None:
        return
    out["phi"][j] = 1.0
    mujoco.mj_jac(model, data, scratch.jacp, None, point, scene.cone_body)
    mujoco.mj_jacDot(model, data, scratch.jdot, None, point, scene.cone_body)
    out["jc"][j] = scratch.jacp
    out["jdot_qd"][j] = scratch.jdot @ data.qvel
    # M(q)⁻¹ J_cᵀ u, the direction of the mass-metric projection (Gauss's principle), from MuJoCo's
    # factorisation of M at this state (computed by mj_fwdPosition, part of mj_step1)
    mujoco.mj_solveM(model, data, scratch.minv_a, (scratch.jacp.T @ out["u"][j])[None, :])
    out["minv_a"][j] = scratch.minv_a[0]
