"""MuJoCo with physics wrong by a known amount (``pgnn.sim.sensitivity``, ``python -m pgnn.sensitivity``).

Checked against MuJoCo itself: size 0 of every kind reproduces MuJoCo's recorded simulation; a
friction error scales the μ MuJoCo's collision puts on the contact, and μ = 0 leaves a contact force
along the normal only; the inertia error stays within its bounds and is seeded; the noise has the
asked-for size. Set-up: two 1 s horizontal circles on the flat plane in the `friction` regime (always
in contact, sliding), after a 0.5 s settling phase.
"""

from __future__ import annotations

import json
import subprocess
import sys

import mujoco
import numpy as np
import pytest
from helpers.configs import TINY_ENV, compose_generate
from helpers.paths import CONF, REPO
from helpers.processes import HANG_GUARD_S
from helpers.worlds import simulated
from hydra import compose, initialize_config_dir

from pgnn import sensitivity as cli
from pgnn.errors import ConfigError
from pgnn.sim import build_scene
from pgnn.sim.harness import mujoco_qacc
from pgnn.sim.sensitivity import Perturbation, perturbations, perturbed_physics, perturbed_predictor, sensitivity

N_TRAJ = 2
MU = 1.0  # conf/regime/friction.yaml: the plane's sliding friction


@pytest.fixture(scope="module")
def world():
    env = compose_generate(
        "env=flat_horizontal", "regime=friction", f"env.n_trajectories={N_TRAJ}", "env.period_s=1",
        "env.sim.settle_s=0.5",
    ).env  # fmt: skip
    scene, _, _, arrays = simulated(env, N_TRAJ)
    return env, scene, arrays


def _contact(model: mujoco.MjModel, q, qd, tau) -> tuple[np.ndarray, np.ndarray] | None:
    """MuJoCo's first contact at (q, q̇, τ): its friction coefficients and its force in the contact frame."""
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:], data.ctrl[:] = q, qd, tau
    mujoco.mj_forward(model, data)
    if data.ncon == 0:
        return None
    force = np.zeros(6)
    mujoco.mj_contactForce(model, data, 0, force)
    return np.array(data.contact[0].friction), force


def _touching_state(model: mujoco.MjModel, arrays) -> tuple[np.ndarray, ...]:
    """The first recorded state where MuJoCo finds the cone in the plane (φ has a tolerance above it)."""
    for at in np.flatnonzero(arrays["tip_dist"] < 0):
        state = (arrays["q"][at], arrays["qd"][at], arrays["tau"][at])
        if _contact(model, *state) is not None:
            return state
    raise AssertionError("no recorded state touches the plane")


def test_no_perturbation_is_mujoco_exactly(world):
    env, scene, arrays = world
    grid = [Perturbation("friction", 0.0), Perturbation("inertia", 0.0, 3), Perturbation("noise", 0.0, 1)]
    rows = sensitivity(env_cfg=env, arrays=arrays, trajectories=range(N_TRAJ), grid=grid, scene=scene)
    assert [(r["kind"], r["seed"]) for r in rows] == [("friction", 0), ("inertia", 3), ("noise", 1)]
    for row in rows:
        for t in row["trajectories"]:
            assert not t["diverged"]
            assert t["tracking_rms_mm"] < 1e-6  # the harness against MuJoCo's recorded steps (test_closed_loop)
            assert abs(t["depth_beyond_mujoco_mm"]) < 1e-6


def test_friction_scales_the_contacts_mu_and_only_that(world):
    _, scene, arrays = world
    state = _touching_state(scene.model, arrays)
    higher = perturbed_physics(scene.model, Perturbation("friction", 0.1))
    base_mu, base_force = _contact(scene.model, *state)
    mu, _ = _contact(higher, *state)
    assert base_mu[0] == pytest.approx(MU)
    assert mu[0] == pytest.approx(1.1 * MU, rel=1e-12)  # the plane's μ, combined by MuJoCo's collision
    np.testing.assert_array_equal(mu[2:], base_mu[2:])  # torsional and rolling as they were
    np.testing.assert_array_equal(higher.body_mass, scene.model.body_mass)
    np.testing.assert_array_equal(scene.model.geom_friction[:, 0] > 0, higher.geom_friction[:, 0] > 0)
    # μ = 0: the plane pushes along its normal only (the contact frame's first axis)
    # μ = 0: the plane pushes along its normal only (the contact frame's first axis), up to the μ of 1e-5
    # that MuJoCo keeps at least (mjMINMU)
    zero_mu, frictionless = _contact(perturbed_physics(scene.model, Perturbation("friction", -1.0)), *state)
    assert zero_mu[0] == pytest.approx(1e-5)
    assert np.linalg.norm(base_force[1:3]) > 1e-3 * abs(base_force[0])  # sliding: friction acts in the data
    assert frictionless[0] > 0
    assert np.abs(frictionless[1:3]).max() <= 1e-5 * frictionless[0] * (1 + 1e-9)


def test_an_inertia_error_is_bounded_seeded_and_keeps_the_contact(world):
    _, scene, _ = world
    base = scene.model
    wrong = perturbed_physics(base, Perturbation("inertia", 0.1, 2))
    massive = base.body_mass > 0  # the plane's and the cone's mount bodies carry no mass
    ratio = wrong.body_mass[massive] / base.body_mass[massive]
    assert np.all(np.abs(ratio - 1) <= 0.1 + 1e-12) and np.ptp(ratio) > 0.01
    np.testing.assert_array_equal(wrong.geom_friction, base.geom_friction)
    again = perturbed_physics(base, Perturbation("inertia", 0.1, 2))
    other = perturbed_physics(base, Perturbation("inertia", 0.1, 3))
    np.testing.assert_array_equal(again.body_mass, wrong.body_mass)
    assert not np.array_equal(other.body_mass, wrong.body_mass)
    np.testing.assert_array_equal(base.body_mass, build_scene(world[0]).model.body_mass)  # the scene is untouched


def test_the_noise_has_the_asked_size_and_is_seeded(world):
    _, scene, arrays = world
    rows = slice(0, 2000)
    q, qd, tau = (arrays[k][rows] for k in ("q", "qd", "tau"))
    u, phi = arrays["u"][rows], arrays["phi"][rows]
    std = np.linspace(0.5, 2.0, 7)
    truth = mujoco_qacc(scene.model, mujoco.MjData(scene.model), q, qd, tau)
    noisy = perturbed_predictor(scene, Perturbation("noise", 0.5, 4), qdd_std=std)(q, qd, tau, u, phi)
    measured = (noisy - truth).std(axis=0)
    np.testing.assert_allclose(measured, 0.5 * std, rtol=0.1)  # 2,000 draws: relative standard error 1.6 %
    again = perturbed_predictor(scene, Perturbation("noise", 0.5, 4), qdd_std=std)(q, qd, tau, u, phi)
    other = perturbed_predictor(scene, Perturbation("noise", 0.5, 5), qdd_std=std)(q, qd, tau, u, phi)
    np.testing.assert_array_equal(again, noisy)
    assert not np.allclose(other, noisy)


def test_a_wrong_friction_moves_the_closed_loop(world):
    env, scene, arrays = world
    grid = perturbations(friction=[0.3], seeds=[0])
    [row] = sensitivity(env_cfg=env, arrays=arrays, trajectories=[0], grid=grid, scene=scene)
    assert row["trajectories"][0]["tracking_rms_mm"] > 1e-3  # far above the 1e-6 mm of MuJoCo itself


def test_the_grid_and_bad_perturbations():
    grid = perturbations(friction=[-0.1], inertia=[0.01], noise=[0.1, 0.3], seeds=[0, 1])
    assert [(p.kind, p.size, p.seed) for p in grid] == [
        ("friction", -0.1, 0), ("inertia", 0.01, 0), ("inertia", 0.01, 1),
        ("noise", 0.1, 0), ("noise", 0.1, 1), ("noise", 0.3, 0), ("noise", 0.3, 1),
    ]  # fmt: skip
    for kind, size in [("mass", 0.1), ("friction", -1.5), ("inertia", 1.0), ("inertia", -0.1), ("noise", float("nan"))]:
        with pytest.raises(ValueError, match="must be"):
            Perturbation(kind, size)
    with pytest.raises(ConfigError, match="sensitivity"):
        cli.run(_compose("sensitivity.noise=[-1]"))
    with pytest.raises(ConfigError, match="trajectories"):
        cli.run(_compose("sensitivity.trajectories=0"))


def _compose(*overrides: str):
    """The ``sensitivity`` config (the train config and a ``sensitivity`` node) with ``overrides``."""
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF)):
        return compose(config_name="sensitivity", overrides=list(overrides))


def test_the_command_writes_its_table_and_refuses_bad_settings(tmp_path, data_dir):
    out = tmp_path / "out"
    tiny = [*TINY_ENV, f"paths.data_dir={data_dir}", f"hydra.run.dir={out}"]
    grid = [f"sensitivity.{k}" for k in ("friction=[0.1]", "inertia=[]", "noise=[]", "trajectories=1")]
    done = subprocess.run(
        [sys.executable, "-m", "pgnn.sensitivity", *tiny, *grid],
        cwd=REPO, capture_output=True, text=True, timeout=HANG_GUARD_S,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    results = json.loads((out / "sensitivity.json").read_text())
    assert (results["regime"], results["scenario"]) == ("smooth", "flat") and len(results["dataset_hashes"]) == 1
    [(env, result)] = results["envs"].items()
    assert env == "flat_horizontal" and len(result["trajectories"]) == 1
    [row] = result["rows"]
    assert (row["kind"], row["size"]) == ("friction", 0.1) and len(row["trajectories"]) == 1
    assert row["trajectories"][0]["tracking_rms_mm"] < 1e-6  # `smooth` is frictionless (condim 1): μ is unused
    table = (out / "sensitivity.md").read_text()
    assert "| friction | +0.1 | – | 0 of 1 | – |" in table and table in done.stdout
    bad = subprocess.run(
        [sys.executable, "-m", "pgnn.sensitivity", *tiny, "sensitivity.inertia=[1.5]"],
        cwd=REPO, capture_output=True, text=True, timeout=HANG_GUARD_S,
    )  # fmt: skip
    assert bad.returncode == 2 and bad.stderr.strip().count("\n") == 0 and "inertia" in bad.stderr
