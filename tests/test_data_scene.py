"""The compiled scene: motors, cone placement, collision filtering, Menagerie errors."""

from __future__ import annotations

import itertools

import mujoco
import numpy as np
import pytest
from helpers.configs import compose_generate

from pgnn.errors import MenagerieUnavailable
from pgnn.sim.scene import build_scene


@pytest.fixture(scope="module")
def scene():
    return build_scene(compose_generate("env=flat_horizontal").env)


def test_position_actuators_replaced_by_torque_motors_at_panda_limits(scene):
    m = scene.model
    limits = np.array([87, 87, 87, 87, 12, 12, 12], dtype=float)
    assert m.nu == 7
    assert np.all(m.actuator_trntype == mujoco.mjtTrn.mjTRN_JOINT)
    assert m.actuator_gainprm[:, 0] == pytest.approx(np.ones(7))
    assert np.all(m.actuator_biastype == mujoco.mjtBias.mjBIAS_NONE)
    assert m.actuator_ctrlrange == pytest.approx(np.stack([-limits, limits], axis=1))
    assert m.actuator_forcerange == pytest.approx(np.stack([-limits, limits], axis=1))


def test_cone_apex_is_56mm_out_of_the_flange_along_its_axis(scene):
    m = scene.model
    d = mujoco.MjData(m)
    d.qpos[:] = scene.home_qpos
    mujoco.mj_kinematics(m, d)
    flange = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "attachment_site")
    axis = d.site_xmat[flange].reshape(3, 3)[:, 2]
    assert d.site_xpos[scene.tip_site] == pytest.approx(d.site_xpos[flange] + 0.056 * axis, abs=1e-9)
    # the collision sphere's lowest point along the axis is the apex
    sphere_far = d.geom_xpos[scene.tip_geom] + m.geom_size[scene.tip_geom, 0] * axis
    assert sphere_far == pytest.approx(d.site_xpos[scene.tip_site], abs=1e-9)
    assert m.body_mass[scene.cone_body] == pytest.approx(0.1)


def test_only_the_cone_tip_and_the_plane_can_collide(scene):
    m = scene.model
    colliding = []
    for a, b in itertools.combinations(range(m.ngeom), 2):
        if (m.geom_contype[a] & m.geom_conaffinity[b]) or (m.geom_contype[b] & m.geom_conaffinity[a]):
            colliding.append({a, b})
    assert colliding == [{scene.tip_geom, scene.plane_geom}]


def test_plane_box_has_the_paper_size(scene):
    assert 2 * scene.model.geom_size[scene.plane_geom] == pytest.approx([0.6, 0.475, 0.1])


def test_incline_plane_normal_is_rotated_45_degrees():
    scene = build_scene(compose_generate("env=incline_horizontal").env)
    d = mujoco.MjData(scene.model)
    mujoco.mj_kinematics(scene.model, d)
    box_z = d.geom_xmat[scene.plane_geom].reshape(3, 3)[:, 2]
    assert box_z == pytest.approx([-np.sqrt(0.5), 0, np.sqrt(0.5)])
    assert scene.plane.normal == pytest.approx(box_z)


def test_missing_menagerie_model_names_menagerie_root(tmp_path, monkeypatch):
    monkeypatch.setenv("MENAGERIE_ROOT", str(tmp_path))
    with pytest.raises(MenagerieUnavailable, match="MENAGERIE_ROOT"):
        build_scene(compose_generate().env)
