"""Contact regimes (conf/regime/*), φ with a tolerance and measured observations.

Every regime passes the data checks of helpers/dataset_checks.py on small datasets; the
regime is part of the env config (hash, meta.json, results.json, the report); explicit
overrides win over it; bad names and values fail with one message and write nothing.
"""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from helpers.configs import compose_generate, compose_train
from helpers.dataset_checks import (
    check_contact_jacobians_against_finite_differences,
    check_contact_normal_and_free_samples,
    check_labels_reproduce_on_scene_xml,
    check_torque_within_motor_limits,
    start_energy_ratio,
)
from helpers.files import leaves_nothing
from helpers.processes import python_m
from hydra.errors import MissingConfigException

from pgnn.data import dataset_dir, load_dataset
from pgnn.errors import ConfigError
from pgnn.sim.observation import butterworth_lowpass, zero_phase_lowpass

REGIMES = ("smooth", "friction", "fast", "noisy")
ENVS = ("flat_horizontal", "incline_horizontal", "flat_vertical")
# Small sizes: 2 trajectories; 1 s circles except friction, whose chatter is a property of
# its 10 s sliding speed (at 1 s the tip barely touches the plane).
SMALL = {regime: ["env.n_trajectories=2"] + ([] if regime == "friction" else ["env.period_s=1"]) for regime in REGIMES}
TOLERANCE = "env.phi.tolerance=0.001"


def _env(name: str, regime: str, *overrides: str):
    return compose_generate(f"env={name}", f"regime={regime}", *SMALL[regime], *overrides).env


def _load(data_root, name: str, regime: str, *overrides: str):
    return load_dataset(_env(name, regime, *overrides), data_dir=data_root)


# smooth at its own 10 s circles: the same checks in test_data_generation.py
@pytest.mark.parametrize("env", ENVS)
@pytest.mark.parametrize("regime", [r for r in REGIMES if r != "smooth"])
def test_every_regime_gives_a_valid_dataset(data_root, regime, env):
    cfg = _env(env, regime)
    ds = load_dataset(cfg, data_dir=data_root)
    assert ds.meta["regime"] == regime and ds.meta["config"]["regime"] == regime
    check_labels_reproduce_on_scene_xml(ds, cfg, n=10)
    # 1 s circles hit the 45° plane at ~0.4 m/s and sink ~2 mm in: bounded by the press depth
    check_contact_normal_and_free_samples(ds, cfg, max_depth=cfg.circle.press_depth)
    check_contact_jacobians_against_finite_differences(ds, n=3)
    check_torque_within_motor_limits(ds)
    # clean start, per sample so that it holds for any circle length: the issue's <= 2 % of the
    # energy in the first 0.5 % of the samples is at most 4 times the average energy per sample
    assert start_energy_ratio(ds) <= 4.0


def test_friction_with_a_1mm_tolerance_gives_a_valid_dataset(data_root):
    # python -m pgnn.generate env=flat_horizontal regime=friction (its phi tolerance is 1 mm), small
    cfg = _env("flat_horizontal", "friction")
    assert cfg.phi.tolerance == 0.001  # conf/regime/friction.yaml
    ds = load_dataset(cfg, data_dir=data_root)
    check_labels_reproduce_on_scene_xml(ds, cfg, n=10)
    check_contact_normal_and_free_samples(ds, cfg)
    check_contact_jacobians_against_finite_differences(ds, n=3)
    geometric = _load(data_root, "flat_horizontal", "friction", "env.phi.tolerance=0")
    assert ds.arrays["phi"].mean() > geometric.arrays["phi"].mean()  # the chatter's gaps are < 1 mm
    assert np.array_equal(ds.arrays["qdd"], geometric.arrays["qdd"])  # the tolerance changes phi only


def test_phi_tolerance_changes_phi_and_nothing_else(data_root):
    geometric = _load(data_root, "flat_vertical", "smooth")
    tolerant = _load(data_root, "flat_vertical", "smooth", TOLERANCE)
    for key in ("q", "qd", "tau", "qdd", "q_true", "qdd_true", "tip_pos", "tip_dist", "t"):
        assert np.array_equal(geometric.arrays[key], tolerant.arrays[key]), key  # the physics, bit for bit
    was, now = geometric.arrays["phi"] > 0.5, tolerant.arrays["phi"] > 0.5
    assert np.all(now >= was) and now.sum() > was.sum()
    near = now & ~was
    assert np.all((tolerant.arrays["tip_dist"][near] >= 0) & (tolerant.arrays["tip_dist"][near] < 0.001))
    assert np.all(geometric.arrays["tip_dist"][now] < 0.001) and np.all(tolerant.arrays["tip_dist"][~now] >= 0.001)
    for key in ("u", "jc", "jdot_qd"):
        assert np.array_equal(geometric.arrays[key][was], tolerant.arrays[key][was]), key
    assert geometric.path != tolerant.path


def test_noisy_observes_the_smooth_physics_through_noisy_sensors(data_root):
    smooth = _load(data_root, "flat_vertical", "smooth")
    noisy = _load(data_root, "flat_vertical", "noisy")
    for key in ("q", "qd", "tau", "qdd"):  # the same simulation: noisy's truth is smooth's data
        assert np.array_equal(noisy.arrays[f"{key}_true"], smooth.arrays[key]), key
    for key in ("phi", "u", "jc", "tip_pos"):
        assert np.array_equal(noisy.arrays[key], smooth.arrays[key]), key
    a = noisy.arrays
    assert np.std(a["q"] - a["q_true"]) == pytest.approx(1e-5, rel=0.1)  # conf/regime/noisy.yaml
    assert np.std(a["tau"] - a["tau_true"]) == pytest.approx(0.05, rel=0.1)
    # filtered differences: away from impacts (which the 20 Hz filter smooths out) q̇ and q̈ are
    # the truth plus the noise floor (q̈: 0.016 rad/s² per joint, measured on 10 s circles)
    assert np.median(np.abs(a["qd"] - a["qd_true"])) < 1e-3
    assert 0 < np.median(np.abs(a["qdd"] - a["qdd_true"])) < 0.05
    assert noisy.meta["trajectories"][0]["qdd_observation_rms"] > 0


def test_zero_phase_butterworth_known_answers():
    fs, fc = 1000.0, 20.0
    b, a = butterworth_lowpass(fc, fs)
    assert b.sum() / a.sum() == pytest.approx(1.0)  # unit DC gain
    z = np.exp(2j * np.pi * fc / fs)
    gain = abs(np.polyval(b[::-1], 1 / z) / np.polyval(a[::-1], 1 / z))
    assert gain == pytest.approx(np.sqrt(0.5))  # -3 dB at the cutoff per pass, -6 dB forwards and backwards
    t = np.arange(4000) / fs
    slow = np.sin(2 * np.pi * 2.0 * t)[:, None]
    fast = np.sin(2 * np.pi * 200.0 * t)[:, None]
    inner = slice(500, 3500)  # away from the edges
    filtered = zero_phase_lowpass(slow + fast, cutoff_hz=fc, sample_hz=fs)
    assert filtered[inner] == pytest.approx(slow[inner], abs=2e-3)  # 2 Hz passes with no lag; 200 Hz is gone


def test_the_regime_is_in_the_env_config_and_its_hash():
    dirs = {regime: dataset_dir(_env("flat_horizontal", regime)) for regime in REGIMES}
    assert len(set(dirs.values())) == len(REGIMES)
    friction = _env("flat_horizontal", "friction")
    assert friction.regime == "friction" and friction.plane.condim == 3
    assert list(friction.plane.friction) == [1.0, 0.005, 0.0001]
    assert compose_generate("regime=fast").env.period_s == 1.0
    assert compose_generate().env.regime == "smooth"  # the default


def test_an_explicit_override_wins_over_the_regime():
    assert compose_generate("regime=fast", "env.period_s=2").env.period_s == 2
    assert compose_generate("regime=friction", "env.plane.condim=1").env.plane.condim == 1
    cfg = compose_train("scenario=all", "regime=friction", "scenario.envs.flat_vertical.plane.condim=4")
    assert cfg.regime.regime == "friction"
    assert {name: env.regime for name, env in cfg.scenario.envs.items()} == dict.fromkeys(ENVS, "friction")
    assert {name: env.plane.condim for name, env in cfg.scenario.envs.items()} == {
        "flat_horizontal": 3,
        "incline_horizontal": 3,
        "flat_vertical": 4,
    }


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("env.observation.q_noise_std=-1e-5", r"env.observation.q_noise_std=-1e-05 is invalid: allowed a number in"),
        ("env.observation.q_noise_std=0.5", r"env.observation.q_noise_std=0.5 is invalid"),
        ("env.observation.tau_noise_std=-0.1", r"env.observation.tau_noise_std=-0.1 is invalid"),
        ("env.observation.tau_noise_std=20", r"env.observation.tau_noise_std=20 is invalid"),
        ("env.observation.tau_noise_std=loud", r"env.observation.tau_noise_std='loud' is invalid"),
        ("env.observation.lowpass_hz=0", r"env.observation.lowpass_hz=0 is invalid"),
        ("env.observation.lowpass_hz=60", r"env.observation.lowpass_hz=60.* below the 50 Hz Nyquist"),
        ("env.observation.kind=sensed", r"env.observation.kind='sensed' is invalid: allowed one of \['exact'"),
        ("env.sim.settle_s=0.1", r"env.sim.settle_s=0.1 is invalid with a measured observation"),
        ("env.phi.tolerance=-0.001", r"env.phi.tolerance=-0.001 is invalid: allowed a number in \[0, 0.01\)"),
    ],
)
def test_bad_noise_levels_and_tolerances_fail_clearly_and_write_nothing(tmp_path, override, message):
    with pytest.raises(ConfigError, match=message):
        load_dataset(compose_generate("regime=noisy", override).env, data_dir=tmp_path)
    assert leaves_nothing(tmp_path)


def test_an_unknown_regime_names_the_key_and_lists_the_choices(tmp_path):
    done = python_m("pgnn.generate", "regime=sticky", f"paths.data_dir={tmp_path}")
    assert done.returncode != 0
    assert "regime/sticky" in done.stderr and "Traceback" not in done.stderr
    for choice in REGIMES:
        assert choice in done.stderr
    assert leaves_nothing(tmp_path)
    with pytest.raises(MissingConfigException, match=r"regime/sticky") as err:  # pgnn.train composes the same way
        compose_train("regime=sticky")
    assert all(choice in str(err.value.options) for choice in REGIMES)


def test_a_bad_noise_level_in_training_names_the_scenario_key(tmp_path):
    from pgnn.training import build_datamodule

    key = "scenario.envs.flat_horizontal.observation.q_noise_std"
    with pytest.raises(ConfigError, match=rf"{key}=-1 is invalid"):
        build_datamodule(compose_train("regime=noisy", f"{key}=-1", f"paths.data_dir={tmp_path}"))
    assert leaves_nothing(tmp_path)


def test_training_records_the_regime_and_the_report_shows_it(tmp_path, data_root):
    from pgnn.report import report
    from pgnn.training import train

    tiny = ["scenario.envs.flat_horizontal.n_trajectories=10"]  # fast: 1 s circles already
    paths = [f"paths.data_dir={data_root}", f"paths.output_dir={tmp_path}", f"output_dir={tmp_path / 'run'}"]
    cfg = compose_train("regime=fast", "model=ffnn", "trainer.max_epochs=1", *tiny, *paths, hydra=True)
    results, _ = train(cfg)
    assert results["regime"] == "fast"
    assert json.loads((tmp_path / "run" / "results.json").read_text())["regime"] == "fast"
    env = cfg.scenario.envs.flat_horizontal
    assert env.regime == "fast" and results["dataset_hashes"]["flat_horizontal"] == dataset_dir(env).name[-12:]
    text = report([tmp_path / "run"], tmp_path / "report").read_text()
    assert "Contact regime: `fast`" in text
    (row,) = csv.DictReader((tmp_path / "report" / "results.csv").open())
    assert row["regime"] == "fast"
