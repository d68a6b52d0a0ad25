"""Generated data: contact physics, labels, tracking, determinism, caching and bad input."""

from __future__ import annotations

import ctypes.util
import json
import pathlib

import mujoco
import numpy as np
import pytest
from helpers.configs import compose_generate
from helpers.dataset_checks import (
    check_contact_jacobians_against_finite_differences,
    check_contact_normal_and_free_samples,
    check_labels_reproduce_on_scene_xml,
    check_torque_within_motor_limits,
    start_energy_ratio,
)
from helpers.files import leaves_nothing
from helpers.processes import python_m

from pgnn.data import dataset_dir, load_dataset
from pgnn.errors import ConfigError, IKError
from pgnn.sim.circles import sample_circles
from pgnn.sim.plane import Plane
from pgnn.sim.rollout import SAMPLE_FIELDS

N_TRAJ = 6  # default 10 s circles; enough trajectories to cover every radius


def _env(name: str, *overrides: str):
    return compose_generate(f"env={name}", f"env.n_trajectories={N_TRAJ}", *overrides).env


@pytest.fixture(scope="module")
def datasets(data_root):
    return {
        name: load_dataset(_env(name), data_dir=data_root)
        for name in ("flat_horizontal", "incline_horizontal", "flat_vertical")
    }


def _per_trajectory(ds, key="phi"):
    return [ds.arrays[key][ds.arrays["traj"] == i] for i in range(N_TRAJ)]


def _switches(phi: np.ndarray) -> int:
    return int(np.count_nonzero(np.diff(phi > 0.5)))


def test_npz_has_exactly_the_documented_keys_and_shapes(datasets):
    ds = datasets["flat_horizontal"]
    assert set(ds.arrays) == set(SAMPLE_FIELDS)
    n = N_TRAJ * 1000
    for key, shape in SAMPLE_FIELDS.items():
        assert ds.arrays[key].shape == (n, *shape), key
        assert ds.arrays[key].dtype == (np.int64 if key == "traj" else np.float64), key
    assert ds.arrays["t"][:3] == pytest.approx([0.0, 0.01, 0.02])
    assert ds.meta["n_samples"] == n and len(ds.meta["trajectories"]) == N_TRAJ


# Contact persistence bound: a trajectory may enter and leave contact a few times, never chatter.
@pytest.mark.parametrize(
    ("env", "low", "high", "max_switches"),
    [("flat_horizontal", 0.9, 1.0, 0), ("flat_vertical", 0.3, 0.7, 4), ("incline_horizontal", 0.2, 0.8, 4)],
)
def test_contact_fraction_and_persistence_per_trajectory(datasets, env, low, high, max_switches):
    for i, phi in enumerate(_per_trajectory(datasets[env])):
        fraction = phi.mean()
        if env == "flat_horizontal":
            assert fraction > low, (i, fraction)
        else:
            assert low < fraction < high, (i, fraction)
        assert _switches(phi) <= max_switches, (i, _switches(phi))


@pytest.mark.parametrize("env", ["flat_horizontal", "incline_horizontal", "flat_vertical"])
def test_contact_normal_is_the_plane_normal_and_free_samples_are_zero(datasets, env):
    check_contact_normal_and_free_samples(datasets[env], _env(env))


@pytest.mark.parametrize("env", ["flat_horizontal", "incline_horizontal"])
def test_qdd_label_equals_fresh_forward_dynamics_on_scene_xml(datasets, env):
    check_labels_reproduce_on_scene_xml(datasets[env], _env(env))


def test_exact_observation_stores_the_true_state(datasets):
    for ds in datasets.values():
        for key in ("q", "qd", "tau", "qdd"):
            assert np.array_equal(ds.arrays[key], ds.arrays[f"{key}_true"]), key


def test_recorded_torque_is_within_the_motor_limits(datasets):
    for ds in datasets.values():
        check_torque_within_motor_limits(ds)


@pytest.mark.parametrize("env", ["flat_horizontal", "incline_horizontal", "flat_vertical"])
def test_clean_start_the_first_samples_hold_no_start_transient(datasets, env):
    # the bound: the first 5 samples of each 1,000-sample trajectory (0.5 % of the
    # samples) hold <= 2 % of the standardised target energy; before the settling phase the
    # flat environment's held 34 %
    ds = datasets[env]
    share = start_energy_ratio(ds) * 5 / 1000
    assert share <= 0.02, share
    if env == "flat_horizontal":  # pressed onto the plane all the way round: no free samples at all
        assert np.all(ds.arrays["phi"] > 0.5)


# Free-motion tracking bound: the tip stays within 3 mm RMS of the nominal circle.
FREE_RMS_BOUND_MM = 3.0


@pytest.mark.parametrize("env", ["flat_vertical", "incline_horizontal"])
def test_free_motion_tip_tracks_the_circle(datasets, env):
    ds, cfg = datasets[env], _env(env)
    plane = Plane.from_config(cfg.plane)
    circles = sample_circles(cfg.circle, plane=plane, n_trajectories=N_TRAJ, seed=cfg.seed)
    for circle in circles:
        rows = ds.arrays["traj"] == circle.index
        free = rows & (ds.arrays["phi"] < 0.5) & (ds.arrays["tip_dist"] > 0.002)
        theta = 2 * np.pi * ds.arrays["t"][free] / cfg.period_s
        error_mm = np.linalg.norm(ds.arrays["tip_pos"][free] - circle.points(theta), axis=1) * 1e3
        assert np.sqrt(np.mean(error_mm**2)) < FREE_RMS_BOUND_MM, circle.index


def test_meta_records_config_versions_and_per_trajectory_statistics(datasets):
    ds = datasets["incline_horizontal"]
    meta = json.loads((ds.path / "meta.json").read_text())
    assert meta["config"]["plane"]["incline_deg"] == 45.0
    assert meta["versions"]["mujoco"] == mujoco.__version__
    assert meta["versions"]["mujoco_menagerie"]
    first = meta["trajectories"][0]
    phi0 = _per_trajectory(ds)[0]
    assert first["contact_fraction"] == pytest.approx(phi0.mean())
    assert 0.0 <= first["torque_saturation_fraction"] <= 1.0
    assert ds.path.name == f"incline_horizontal-{meta['hash']}"


def test_preview_png_when_an_opengl_backend_exists(datasets):
    ds = datasets["flat_horizontal"]
    preview = ds.path / "preview.png"
    assert ds.meta["generation"]["preview"] == preview.exists()
    if preview.exists():
        assert preview.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


TINY = ("env.n_trajectories=3", "env.period_s=1")


def test_same_config_gives_bit_identical_arrays_for_any_worker_count(tmp_path):
    env = compose_generate(*TINY).env
    one = load_dataset(env, data_dir=tmp_path / "a", workers=1)
    again = load_dataset(env, data_dir=tmp_path / "b", workers=1)
    two = load_dataset(env, data_dir=tmp_path / "c", workers=2)
    for key in SAMPLE_FIELDS:
        assert np.array_equal(one.arrays[key], again.arrays[key]), key
        assert np.array_equal(one.arrays[key], two.arrays[key]), key


def test_cache_is_reused_and_invalidated_by_any_generation_setting(tmp_path, monkeypatch):
    env = compose_generate(*TINY).env
    first = load_dataset(env, data_dir=tmp_path)

    import pgnn.data.dataset as dataset_module

    def fail(*args, **kwargs):
        raise AssertionError("regenerated although the cache was valid")

    monkeypatch.setattr(dataset_module, "_generate_into", fail)
    reused = load_dataset(env, data_dir=tmp_path)
    assert reused.path == first.path
    monkeypatch.undo()

    for override in ("env.plane.solref=[0.03,1.0]", "env.controller.kp=150", "env.seed=1", "env.period_s=2"):
        changed = compose_generate(*TINY, override).env
        assert dataset_dir(changed, tmp_path) != first.path, override


def test_truncated_data_npz_is_detected_and_regenerated(tmp_path):
    env = compose_generate(*TINY).env
    good = load_dataset(env, data_dir=tmp_path)
    expected = {k: v.copy() for k, v in good.arrays.items()}
    npz = good.path / "data.npz"
    npz.write_bytes(npz.read_bytes()[: npz.stat().st_size // 2])
    with pytest.warns(UserWarning, match="corrupt"):
        again = load_dataset(env, data_dir=tmp_path)
    for key in SAMPLE_FIELDS:
        assert np.array_equal(again.arrays[key], expected[key])


def test_data_dir_defaults_to_pgnn_data_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("PGNN_DATA_DIR", str(tmp_path / "from-env"))
    cfg = compose_generate(*TINY)
    assert pathlib.Path(cfg.paths.data_dir) == tmp_path / "from-env"
    assert dataset_dir(cfg.env, None).parent == tmp_path / "from-env"


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("env.circle.radii=[0.05,-0.01]", r"env.circle.radii=\[0.05, -0.01\] is invalid: allowed a non-empty"),
        ("env.circle.radii=[]", r"env.circle.radii=\[\] is invalid"),
        ("env.period_s=0", r"env.period_s=0 is invalid: allowed a number > 0"),
        ("env.period_s=-1", r"env.period_s=-1 is invalid"),
        ("env.n_trajectories=0", r"env.n_trajectories=0 is invalid: allowed an integer >= 1"),
        ("env.n_trajectories=2.5", r"env.n_trajectories=2.5 is invalid"),
        ("env.n_trajectories=many", r"env.n_trajectories='many' is invalid"),
        ("env.circle.orientation=diagonal", r"env.circle.orientation='diagonal' is invalid"),
        ("env.sim.integrator=leapfrog", r"env.sim.integrator='leapfrog' is invalid: allowed one of \['euler'"),
        ("env.sim.timestep=0", r"env.sim.timestep=0 is invalid"),
        ("env.sim.record_hz=300", r"1 / \(record_hz \* timestep\) must be a whole number"),
        ("env.period_s=0.005", r"env.period_s=0.005 must be a whole number of samples"),
        ("env.plane.incline_deg=90", r"env.plane.incline_deg=90 is invalid: allowed a number in \[0, 90\)"),
        ("env.plane.size=[0.6,0.475]", r"env.plane.size=\[0.6, 0.475\] is invalid: allowed 3 numbers > 0"),
        ("env.plane.friction=[-0.1,0,0]", r"env.plane.friction=\[-0.1, 0, 0\] is invalid"),
        ("env.plane.condim=2", r"env.plane.condim=2 is invalid: allowed 1, 3, 4 or 6"),
        ("env.cone.height=-0.056", r"env.cone.height=-0.056 is invalid"),
        ("env.cone.tip_radius=0.1", r"env.cone.tip_radius=0.1 is invalid: must be smaller than env.cone.height"),
        ("env.cone.segments=2", r"env.cone.segments=2 is invalid: allowed an integer >= 3"),
        ("env.robot.torque_limits=[87,87,87]", r"env.robot.torque_limits=\[87, 87, 87\] is invalid: allowed 7"),
        ("env.controller.kp=-1", r"env.controller.kp=-1 is invalid"),
        ("env.circle.waypoints=2", r"env.circle.waypoints=2 is invalid"),
        ("env.circle.offset_range=[0.01,0.01]", r"env.circle.offset_range=\[0.01, 0.01\] is invalid"),
        ("env.seed=-3", r"env.seed=-3 is invalid: allowed an integer >= 0"),
        ("env.sim.warmstart=maybe", r"env.sim.warmstart='maybe' is invalid: allowed true or false"),
        ("env.render.width=0", r"env.render.width=0 is invalid"),
    ],
)
def test_bad_generation_settings_fail_clearly_and_cache_nothing(tmp_path, override, message):
    with pytest.raises(ConfigError, match=message):
        load_dataset(compose_generate(*TINY, override).env, data_dir=tmp_path)
    assert leaves_nothing(tmp_path)


@pytest.mark.parametrize("workers", [0, -1, 1.5, "two"])
def test_bad_worker_count_fails_clearly(tmp_path, workers):
    with pytest.raises(ConfigError, match=r"workers=.* is invalid: allowed an integer >= 1"):
        load_dataset(compose_generate(*TINY).env, data_dir=tmp_path, workers=workers)
    assert leaves_nothing(tmp_path)


def test_unreachable_circle_names_trajectory_and_target_and_caches_nothing(tmp_path):
    # the plane slid 0.45 m further out: the circles stay on it but leave the arm's reach
    env = compose_generate(*TINY, "env.plane.pos=[1.0,0.115,0.28]", "env.circle.centre=[0.2,0.0,-0.003]").env
    with pytest.raises(IKError, match=r"trajectory 0 .*IK failed at waypoint \d+, target \[") as err:
        load_dataset(env, data_dir=tmp_path)
    assert "cannot reach" in str(err.value)
    assert leaves_nothing(tmp_path)


def test_cli_prints_the_dataset_directory_last(tmp_path):
    done = python_m("pgnn.generate", "env=flat_vertical", *TINY, f"paths.data_dir={tmp_path}", "workers=2")
    assert done.returncode == 0, done.stderr
    last = pathlib.Path(done.stdout.strip().splitlines()[-1])
    assert last.parent == tmp_path and last.name.startswith("flat_vertical-")
    assert (last / "meta.json").is_file()


def test_cli_unknown_env_lists_the_choices(tmp_path):
    done = python_m("pgnn.generate", "env=flat_diagonal", f"paths.data_dir={tmp_path}")
    assert done.returncode != 0
    for choice in ("flat_horizontal", "incline_horizontal", "flat_vertical"):
        assert choice in done.stderr
    assert leaves_nothing(tmp_path)


def test_cli_bad_value_is_one_line_not_a_traceback(tmp_path):
    done = python_m("pgnn.generate", "env.period_s=-5", f"paths.data_dir={tmp_path}")
    assert done.returncode == 2
    assert "env.period_s=-5" in done.stderr and "Traceback" not in done.stderr


def test_no_opengl_backend_gives_a_warning_not_a_crash(datasets, tmp_path, monkeypatch):
    from pgnn import opengl
    from pgnn.sim.preview import render_preview

    ds = datasets["flat_horizontal"]
    monkeypatch.setattr(opengl, "preview_backends", lambda: ["glfw"])  # the only backend offered...
    monkeypatch.delenv("DISPLAY", raising=False)  # ...needs a display: none here
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    out = tmp_path / "preview.png"
    with pytest.warns(UserWarning, match="no preview.png.*glfw"):
        assert render_preview(ds.path / "scene.xml", ds.arrays, out) is False
    assert not out.exists()


@pytest.mark.skipif(
    not (ctypes.util.find_library("EGL") or ctypes.util.find_library("OSMesa")), reason="no headless OpenGL library"
)
def test_a_user_backend_that_cannot_render_falls_back_to_a_headless_one(datasets, tmp_path, monkeypatch):
    from pgnn.sim.preview import render_preview

    ds = datasets["flat_horizontal"]
    monkeypatch.setenv("MUJOCO_GL", "glfw")  # GLFW needs a display: none here
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    out = tmp_path / "preview.png"
    assert render_preview(ds.path / "scene.xml", ds.arrays, out) is True
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_contact_jacobian_and_its_time_derivative_against_finite_differences(datasets):
    check_contact_jacobians_against_finite_differences(datasets["incline_horizontal"])


def test_joint_path_closes_on_itself_without_a_kink_at_the_seam():
    from pgnn.sim.rollout import plan_joint_path
    from pgnn.sim.scene import build_scene

    env = _env("flat_horizontal")
    scene = build_scene(env)
    for circle in sample_circles(env.circle, plane=scene.plane, n_trajectories=3, seed=env.seed):
        q, _ = plan_joint_path(scene, circle, env)
        # second difference of the periodic waypoint sequence: a seam between the last and
        # the first waypoint would show as a kink there (the smooth flat circle has none elsewhere)
        kink = np.linalg.norm(np.roll(q, -1, axis=0) - 2 * q + np.roll(q, 1, axis=0), axis=1)
        assert max(kink[0], kink[-1]) <= 1.2 * kink[1:-1].max(), circle.index
