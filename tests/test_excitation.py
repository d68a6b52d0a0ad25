"""Excited data (conf/excitation/*, pgnn/sim/excitation.py): ``excitation=dither`` adds seeded,
band-limited torque noise to the controller's torque; ``excitation=none`` is the data as before.

The recorded torque is checked against the controller's law recomputed here (MuJoCo's mass matrix
and bias forces at the recorded state, the joint reference from the planned path): without
excitation the two agree to rounding; with dither they differ by exactly the dither.
"""

from __future__ import annotations

import hashlib

import mujoco
import mujoco_menagerie
import numpy as np
import pytest
from helpers.configs import compose_generate, compose_train
from helpers.dataset_checks import (
    check_contact_jacobians_against_finite_differences,
    check_contact_normal_and_free_samples,
    check_labels_reproduce_on_scene_xml,
    check_torque_within_motor_limits,
)
from omegaconf import OmegaConf

from pgnn.data import dataset_dir, load_dataset
from pgnn.errors import ConfigError
from pgnn.sim import build_scene, plan_joint_path, sample_circles, simulation_steps
from pgnn.sim.excitation import Excitation, band_limited_noise, trajectory_rng
from pgnn.sim.rollout import SAMPLE_FIELDS
from pgnn.sim.spline import periodic_cubic_spline

# 2 one-second circles (200 samples) on the flat plane
SMALL = ("env=flat_horizontal", "env.n_trajectories=2", "env.period_s=1")
# conf/excitation/dither.yaml and docs/data.md "Excitation": RMS per joint (N m) and bandwidth
DOCUMENTED_LEVEL = [0.02, 1.1, 0.026, 0.88, 0.067, 0.077, 0.0016]
DOCUMENTED_BANDWIDTH_HZ = 20.0
LIMITS = np.array([87, 87, 87, 87, 12, 12, 12], dtype=float)

# Computed before excitation existed (commit d9e78ac, MuJoCo 4.2.0, Menagerie's Panda model oid
# 3d2262eeb81ecec19abfa31dd509e35abbb33e67): `git archive d9e78ac`, then in that tree
# load_dataset(compose_generate(*SMALL).env) and dataset_dir(...).name[-12:]; the array digest
# is _digest(...) below of its data.npz. Our dataset hashes name these versions, so the
# literals hold only for them.
BEFORE_MUJOCO, BEFORE_MODEL_OID = "4.2.0", "3d2262eeb81ecec19abfa31dd509e35abbb33e67"
BEFORE_HASH = "ef282f678ebf"
BEFORE_ARRAYS_SHA256 = "b506c5709d2959f6b880790a4cd7ca83444faea94643c470962cfe693d3d9c57"
# The same, for every env x regime composed by `python -m pgnn.generate env=<env> regime=<regime>`
# (default sizes), from the tree of d9e78ac (conf/regime/fast.yaml as it was then).
BEFORE_HASHES = {
    ("flat_horizontal", "smooth"): "c8a65fc8f903",
    ("flat_horizontal", "friction"): "c3ca9420e2da",
    ("flat_horizontal", "noisy"): "c28847476c13",
    ("flat_vertical", "smooth"): "bba77cafd296",
    ("flat_vertical", "friction"): "df6e23a45c71",
    ("flat_vertical", "noisy"): "b946bdb4aa35",
    ("incline_horizontal", "smooth"): "8b80d07a339a",
    ("incline_horizontal", "friction"): "86f1ac2adc8f",
    ("incline_horizontal", "noisy"): "98ebd9ed2859",
}


def _env(*overrides: str):
    return compose_generate(*SMALL, *overrides).env


@pytest.fixture(scope="module")
def plain(data_root):
    return load_dataset(_env(), data_dir=data_root)


@pytest.fixture(scope="module")
def dithered(data_root):
    return load_dataset(_env("excitation=dither"), data_dir=data_root)


@pytest.fixture(scope="module")
def references(plain):
    """The joint reference at the samples (the same for both datasets: the dither does not change the plan)."""
    return _references(_env(), plain)


def _digest(arrays) -> str:
    h = hashlib.sha256()
    for key in SAMPLE_FIELDS:
        x = np.ascontiguousarray(arrays[key])
        h.update(key.encode())
        h.update(str(x.dtype).encode())
        h.update(x.tobytes())
    return h.hexdigest()


def _same_software() -> bool:
    return mujoco.__version__ == BEFORE_MUJOCO and mujoco_menagerie.get("franka_emika_panda").oid == BEFORE_MODEL_OID


def _references(env_cfg, ds) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The joint reference (q, qd, qdd) at every recorded sample, from the planned circles."""
    scene = build_scene(env_cfg)
    circles = sample_circles(env_cfg.circle, plane=scene.plane, n_trajectories=2, seed=int(env_cfg.seed))
    refs = [np.empty_like(ds.arrays["q"]) for _ in range(3)]
    for circle in circles:
        rows = ds.arrays["traj"] == circle.index
        q_way, _ = plan_joint_path(scene, circle, env_cfg)
        for ref, values in zip(refs, periodic_cubic_spline(q_way, period=1.0, times=ds.arrays["t"][rows]), strict=True):
            ref[rows] = values
    return tuple(refs)


def _torque_minus_controller(ds, references) -> np.ndarray:
    """Recorded torque minus the computed-torque law (Kp 180, Kd 120, clipped) at the recorded state."""
    model = mujoco.MjModel.from_xml_path(str(ds.path / "scene.xml"))
    data = mujoco.MjData(model)
    q_ref, qd_ref, qdd_ref = references
    a = ds.arrays
    residual = np.empty_like(a["tau_true"])
    for j in range(len(residual)):
        data.qpos[:], data.qvel[:] = a["q_true"][j], a["qd_true"][j]
        mujoco.mj_forward(model, data)
        wanted = qdd_ref[j] + 180.0 * (q_ref[j] - a["q_true"][j]) + 120.0 * (qd_ref[j] - a["qd_true"][j])
        tau = np.empty(7)
        mujoco.mj_mulM(model, data, tau, wanted)
        tau += data.qfrc_bias - data.qfrc_passive
        residual[j] = a["tau_true"][j] - np.clip(tau, -LIMITS, LIMITS)
    return residual


def _dither_at_samples(env_cfg, ds) -> np.ndarray:
    steps = simulation_steps(env_cfg)
    rows = np.flatnonzero((steps >= 0) & (steps % 10 == 0) & (steps < 1000))  # 100 Hz samples of 1 kHz steps
    excitation = Excitation.from_env(env_cfg)
    out = np.empty_like(ds.arrays["tau_true"])
    for index in range(2):
        full = excitation.torque(len(steps), 0.001, trajectory_rng(env_cfg.seed, index))
        out[ds.arrays["traj"] == index] = full[rows]
    return out


def test_dithered_labels_reproduce_with_a_fresh_mj_forward_and_the_data_validate(dithered):
    env_cfg = _env("excitation=dither")
    check_labels_reproduce_on_scene_xml(dithered, env_cfg)  # at the recorded (q_true, qd_true, tau_true)
    check_contact_normal_and_free_samples(dithered, env_cfg)
    check_torque_within_motor_limits(dithered)
    check_contact_jacobians_against_finite_differences(dithered)
    assert dithered.meta["excitation"] == "dither" and dithered.meta["config"]["excitation"]["name"] == "dither"


def test_without_excitation_the_torque_is_the_controllers_law_with_dither_it_is_that_plus_the_dither(
    plain, dithered, references
):
    np.testing.assert_array_equal(plain.arrays["t"], dithered.arrays["t"])
    assert np.abs(_torque_minus_controller(plain, references)).max() < 1e-9
    env_cfg = _env("excitation=dither")
    residual = _torque_minus_controller(dithered, references)
    np.testing.assert_allclose(residual, _dither_at_samples(env_cfg, dithered), rtol=0, atol=1e-9)
    rms = np.sqrt(np.mean(residual**2, axis=0))  # what was added, at the 200 samples: about the documented level
    np.testing.assert_allclose(rms, DOCUMENTED_LEVEL, rtol=0.3)


def test_torque_is_no_longer_a_function_of_state_and_reference(plain, dithered, references):
    """A least-squares fit of τ on (1, q, q̇, q_ref, q̇_ref, q̈_ref) leaves a residual of a good part of the dither.

    Not all of it: the closed loop answers the dither's slow part, so that part shows in the state
    (and 37 coefficients fitted to 200 samples absorb some of it too); measured 0.3-0.56 of the level.
    """

    def fit_residual(ds):
        q_ref, qd_ref, qdd_ref = references
        a = ds.arrays
        x = np.hstack([np.ones((len(a["q"]), 1)), a["q_true"], a["qd_true"], q_ref, qd_ref, qdd_ref])
        tau = a["tau_true"]
        coef, *_ = np.linalg.lstsq(x, tau, rcond=None)
        return np.sqrt(np.mean((tau - x @ coef) ** 2, axis=0))

    before, after = fit_residual(plain), fit_residual(dithered)
    print("least-squares residual RMS per joint, N m: none", before, "dither", after)
    assert np.all(after > 3 * before), (before, after)
    assert np.all(after > 0.2 * np.array(DOCUMENTED_LEVEL)), after


def test_dither_is_deterministic_by_seed_and_differs_across_trajectories():
    excitation = Excitation(name="dither", level=np.array(DOCUMENTED_LEVEL), bandwidth_hz=DOCUMENTED_BANDWIDTH_HZ)
    one = excitation.torque(4000, 0.001, trajectory_rng(0, 0))
    np.testing.assert_array_equal(one, excitation.torque(4000, 0.001, trajectory_rng(0, 0)))
    for other in (trajectory_rng(0, 1), trajectory_rng(1, 0)):  # another circle, another env seed
        two = excitation.torque(4000, 0.001, other)
        correlation = [np.corrcoef(one[:, j], two[:, j])[0, 1] for j in range(7)]
        assert np.max(np.abs(correlation)) < 0.3, correlation
    # a stream of its own, not the measurement noise's (rollout.py seeds that [seed, index, 1])
    measurement = band_limited_noise(np.random.default_rng([0, 0, 1]), 4000, 7, timestep=0.001, bandwidth_hz=20.0)
    assert np.max(np.abs([np.corrcoef(one[:, j], measurement[:, j])[0, 1] for j in range(7)])) < 0.3


def test_dither_is_band_limited_and_at_its_level():
    excitation = Excitation(name="dither", level=np.array(DOCUMENTED_LEVEL), bandwidth_hz=DOCUMENTED_BANDWIDTH_HZ)
    d = excitation.torque(13000, 0.001, trajectory_rng(0, 3))  # a 10 s circle's stream: 3 s settling + 10 s
    np.testing.assert_allclose(np.sqrt(np.mean(d**2, axis=0)), DOCUMENTED_LEVEL, rtol=1e-12)
    np.testing.assert_allclose(d.mean(axis=0), 0.0, atol=1e-12)
    power = np.abs(np.fft.rfft(d, axis=0)) ** 2
    frequency = np.fft.rfftfreq(len(d), d=0.001)
    assert np.all(power[frequency > DOCUMENTED_BANDWIDTH_HZ].sum(0) < 1e-20 * power.sum(0))
    # a window of it (the 10 s circle, Hann-windowed, not the whole periodic stream): most power below too
    window = d[3000:] * np.hanning(10000)[:, None]
    power = np.abs(np.fft.rfft(window, axis=0)) ** 2
    below = power[np.fft.rfftfreq(10000, d=0.001) <= DOCUMENTED_BANDWIDTH_HZ].sum(0) / power.sum(0)
    assert np.all(below > 0.99), below
    # and it is broadband up to the bandwidth: the upper half of the band holds a fair share
    upper = power[(np.fft.rfftfreq(10000, d=0.001) > 10) & (np.fft.rfftfreq(10000, d=0.001) <= 20)].sum(0)
    assert np.all(upper / power.sum(0) > 0.3)


def test_the_config_carries_the_documented_dither_to_every_env():
    for compose in (
        lambda *o: compose_generate(*o).env,
        lambda *o: compose_train("scenario=all", *o).scenario.envs.flat_vertical,
    ):
        env = compose("excitation=dither")
        assert env.excitation.name == "dither"
        assert list(env.excitation.level) == DOCUMENTED_LEVEL and env.excitation.bandwidth_hz == DOCUMENTED_BANDWIDTH_HZ
        assert compose().excitation.name == "none"  # the default
    cfg = compose_train("scenario=all", "excitation=dither")
    assert cfg.excitation.name == "dither"  # what results.json records
    assert {e.excitation.name for e in cfg.scenario.envs.values()} == {"dither"}
    assert compose_generate("excitation=dither", "env.excitation.bandwidth_hz=10").env.excitation.bandwidth_hz == 10


def test_excitation_none_gives_the_arrays_and_hash_of_before(plain):
    if not _same_software():
        pytest.skip(f"literals computed with MuJoCo {BEFORE_MUJOCO} and Panda model {BEFORE_MODEL_OID[:8]}")
    assert plain.hash == BEFORE_HASH and plain.path.name == f"flat_horizontal-{BEFORE_HASH}"
    assert _digest(plain.arrays) == BEFORE_ARRAYS_SHA256
    assert "excitation" not in plain.meta["trajectories"][0] and plain.meta["excitation"] == "none"
    for regime in ("smooth", "friction", "noisy"):
        train_envs = compose_train("scenario=all", f"regime={regime}").scenario.envs
        for env in ("flat_horizontal", "incline_horizontal", "flat_vertical"):
            expected = BEFORE_HASHES[env, regime]
            assert dataset_dir(compose_generate(f"env={env}", f"regime={regime}").env).name[-12:] == expected
            assert dataset_dir(train_envs[env]).name[-12:] == expected


def test_dither_is_in_the_hash_and_an_env_without_the_node_is_none(dithered):
    none_env = OmegaConf.create(OmegaConf.to_container(_env()))
    assert dataset_dir(_env("excitation=dither")) != dataset_dir(none_env)
    assert dataset_dir(_env("excitation=dither", "env.excitation.bandwidth_hz=10")) != dataset_dir(
        _env("excitation=dither")
    )
    none_env.pop("excitation")  # an env config written before excitation existed
    assert dataset_dir(none_env) == dataset_dir(_env())
    assert Excitation.from_env(none_env).torque(10, 0.001, trajectory_rng(0, 0)) is None


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("env.excitation.name=shake", r"env\.excitation\.name='shake' is invalid"),
        ("env.excitation.level=[1,1,1,1,1,1]", r"env\.excitation\.level=.* is invalid"),
        ("env.excitation.level=[1,1,1,1,2,1,1]", r"below a tenth of its motor limit"),
        ("env.excitation.bandwidth_hz=600", r"env\.excitation\.bandwidth_hz=600 is invalid"),
        ("env.excitation.bandwidth_hz=0.01", r"env\.excitation\.bandwidth_hz=0\.01 is invalid"),
    ],
)
def test_bad_excitation_settings_fail_clearly_and_write_nothing(tmp_path, override, message):
    with pytest.raises(ConfigError, match=message):
        load_dataset(_env("excitation=dither", override), data_dir=tmp_path)
    assert not any(tmp_path.iterdir())
