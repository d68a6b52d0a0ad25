"""Runs rolled out in lockstep (``pgnn.training.rollouts.evaluate_runs``) score bitwise what each run scores alone.

The reference is ``evaluate_run``: each run alone, its model called on its own trajectories only,
so a row given to the wrong model, reference or start point shows; the stacked networks' forward
is checked against ``DynamicsModule.predict`` (``test_a_stacked_row_is_its_own_model``). Eleven tiny runs of one env
(helpers.configs.TINY_ENV, one epoch): two PGNN seeds and an FFNN (one stack of three members), a
projected model (a stack of its own), models on the rigid-body prior (two residual seeds at ε = 0, one
stack; a walled residual, another; two contact_force seeds at ε = 0.1, a third) and two baselines (rigid_body,
constant).
"""

from __future__ import annotations

import copy
import itertools
import json
import pathlib

import mujoco
import numpy as np
import pytest
from helpers.configs import make_cfg
from omegaconf import OmegaConf, open_dict

from pgnn import training
from pgnn.modules.lockstep import lockstep_predictor, stack_key
from pgnn.modules.networks import MLP
from pgnn.sim.lockstep import per_model
from pgnn.training import rollouts

RUNS = {
    "pgnn0": ("seed=0",),
    "pgnn1": ("seed=1",),
    "ffnn": ("model=ffnn", "seed=2"),
    "projected": ("model=projected", "seed=0"),
    "residual": ("model=residual", "seed=0"),
    "residual1": ("model=residual", "seed=1"),  # with residual: a structured stack of two
    "residual_wall": ("model=residual_wall", "seed=1"),
    "contact_force": ("model=contact_force", "model.prior.error=0.1", "seed=0"),
    "contact_force1": ("model=contact_force", "model.prior.error=0.1", "seed=1"),  # a contact_force stack of two
    "rigid_body": ("model=rigid_body",),
    "constant": ("model=constant",),
}
TWO_TEST_TRAJECTORIES = ("data.test_fraction=0.2",)  # 2 of the tiny env's 10: rows of several references per model


@pytest.fixture(scope="module")
def sweep(tmp_path_factory, data_dir) -> pathlib.Path:
    root = tmp_path_factory.mktemp("lockstep") / "sweep"
    for name, overrides in RUNS.items():
        cfg = make_cfg(
            root / name, data_dir, *overrides, *TWO_TEST_TRAJECTORIES, "trainer.max_epochs=1", "trainer.compile=false"
        )
        training.train(cfg)
        task = copy.deepcopy(cfg)
        with open_dict(task):
            del task["hydra"]
        (root / name / ".hydra").mkdir(parents=True, exist_ok=True)
        OmegaConf.save(task, root / name / ".hydra" / "config.yaml")
    return root


@pytest.fixture(scope="module")
def both(sweep) -> tuple[dict, dict]:
    dirs = [sweep / name for name in RUNS]
    alone = {d.name: rollouts.evaluate_run(d, trajectories=2) for d in dirs}
    together = {d.name: r for d, r in rollouts.evaluate_runs(dirs, trajectories=2)}
    return alone, together


def _flat(obj, path=""):
    if isinstance(obj, dict):
        return [item for k, v in obj.items() for item in _flat(v, f"{path}/{k}")]
    if isinstance(obj, list):
        return [item for i, v in enumerate(obj) for item in _flat(v, f"{path}/{i}")]
    return [(path, obj)]


def _without_wall_time(rollouts: dict) -> list:
    return _flat({k: v for k, v in rollouts.items() if k != "wall_time_s"})


def test_lockstep_scores_equal_each_run_alone(both, sweep):
    alone, together = both
    assert set(together) == set(RUNS)
    for name in RUNS:
        a, b = _without_wall_time(alone[name]), _without_wall_time(together[name])
        assert [k for k, _ in a] == [k for k, _ in b], name
        assert alone[name]["n_trajectories"] == 2 == together[name]["n_trajectories"]
        assert a == b, name  # bitwise: a row's q̈ does not depend on the rows beside it
    # what is on disk is the lockstep's
    assert json.loads((sweep / "pgnn0" / "rollouts.json").read_text()) == json.loads(json.dumps(together["pgnn0"]))


def _networks(sweep, *names):
    from pgnn.modules.dynamics_module import DynamicsModule
    from pgnn.run_dir import RunDir

    runs = [RunDir(sweep / name) for name in names]
    return [DynamicsModule.load(str(run.checkpoint_file(run.read_results()))) for run in runs]


def test_networks_of_one_architecture_share_a_stack(sweep):
    pgnn0, ffnn, projected, residual, walled, contact = _networks(
        sweep, "pgnn0", "ffnn", "projected", "residual", "residual_wall", "contact_force"
    )
    assert isinstance(pgnn0.net, MLP)
    assert stack_key(pgnn0) == stack_key(ffnn) != stack_key(projected)
    keys = [stack_key(n) for n in (ffnn, residual, walled, contact)]
    assert None not in keys and len(set(keys)) == 4  # a structure, its prior and its wall each set a stack apart


def test_a_stacked_row_is_its_own_model(sweep):
    """One stacked call on rows of several members: each row as its model's ``DynamicsModule.predict``."""
    from pgnn.modules.predictors import network_predictor, tip_distances
    from pgnn.run_dir import RunDir
    from pgnn.sim import build_scene

    names = ("pgnn0", "pgnn1", "ffnn", "residual", "residual_wall", "contact_force", "contact_force1")
    nets = _networks(sweep, *names)
    # the two contact_force members learnt from the same data: give one another force scale, so a row scaled by
    # the other member's shows (rows per member differ from the members per stack, as in a study's rollouts)
    nets[-1].normaliser.force_scale.mul_(3.0)
    scene = build_scene(RunDir(sweep / "pgnn0").load_config().scenario.envs.flat_horizontal)
    rng = np.random.default_rng(0)
    b = 24
    # states about the arm's pose over the plane, two thirds of them in contact with the tip 1-20 mm into it
    candidates = np.array([0.0, 0.3, 0.0, -2.0, 0.0, 2.3, 0.8]) + 0.3 * rng.normal(size=(4000, 7))
    depth = tip_distances(scene, mujoco.MjData(scene.model), candidates)
    deep, clear = np.flatnonzero((depth < -1e-3) & (depth > -2e-2)), np.flatnonzero(depth > 1e-2)
    q = candidates[np.concatenate([deep[: 2 * b // 3], clear[: b - 2 * b // 3]])]
    qd, tau = rng.normal(size=(b, 7)), 5.0 * rng.normal(size=(b, 7))
    u, phi = np.tile([0.0, 0.0, 1.0], (b, 1)), (np.arange(b) < 2 * b // 3).astype(float)
    contact = {"jc": rng.normal(size=(b, 3, 7)), "minv_a": rng.normal(size=(b, 7)), "jdot_qd": rng.normal(size=(b, 3))}
    models = rng.permutation(np.arange(b) % len(nets))
    stacked = lockstep_predictor(nets, scene)(q, qd, tau, u, phi, **contact, models=models, groups=models)
    one_by_one = per_model([network_predictor(n, scene) for n in nets])(
        q, qd, tau, u, phi, **contact, models=models, groups=models
    )
    for m, name in enumerate(names):
        rows = models == m
        scale = np.abs(one_by_one[rows]).max()
        np.testing.assert_allclose(stacked[rows], one_by_one[rows], rtol=1e-5, atol=1e-5 * scale, err_msg=name)
    # the wall acted on some of the walled model's rows: they moved far more than float32 rounding
    unwalled = copy.deepcopy(nets[names.index("residual_wall")])
    unwalled.hparams["wall_hz"] = None  # its member's wall (MemberSpec.wall_hz)
    rows = models == names.index("residual_wall")
    moved = np.abs(stacked[rows] - network_predictor(unwalled, scene)(q, qd, tau, u, phi, **contact)[rows])
    assert np.count_nonzero(moved.max(axis=1) > 1e-3) > 0


def test_a_stacked_row_does_not_depend_on_the_rows_beside_it():
    """Each row of ``row_exact_forward`` equals that row alone in a stack of its member alone, bitwise."""
    import torch

    from pgnn.modules.lockstep import row_exact_forward

    gen = torch.Generator().manual_seed(0)
    widths = (25, 21, 21, 7)
    k, b = 5, 9
    params = []
    for n_in, n_out in itertools.pairwise(widths):
        params += [torch.randn(k, n_in, n_out, generator=gen), torch.randn(k, 1, n_out, generator=gen)]
    x = torch.randn(k, b, widths[0], generator=gen)
    together = row_exact_forward(params, x)
    for m in range(k):
        member = [p[m : m + 1] for p in params]
        for r in range(b):
            assert torch.equal(row_exact_forward(member, x[m : m + 1, r : r + 1])[0, 0], together[m, r])
    relu = x
    for i in range(0, len(params), 2):  # the same function as the batched product (torch.baddbmm)
        relu = torch.baddbmm(params[i + 1], relu, params[i])
        relu = torch.relu(relu) if i + 2 < len(params) else relu
    torch.testing.assert_close(together, relu, rtol=1e-5, atol=1e-4)


def test_a_test_set_rolled_out_in_parts_scores_the_same(both, sweep, monkeypatch):
    """More rows than ``LOCKSTEP_ROWS`` go in parts (memory): each run's scores are bitwise those alone."""
    alone, _ = both
    monkeypatch.setattr(rollouts, "LOCKSTEP_ROWS", 7)  # 2 trajectories: parts of 3 runs, 3, 3 and 1
    parts = {d.name: r for d, r in rollouts.evaluate_runs([sweep / name for name in RUNS], trajectories=2)}
    for name in RUNS:
        assert _without_wall_time(parts[name]) == _without_wall_time(alone[name]), name
