"""Runs rolled out in lockstep (``pgnn.training.rollouts.evaluate_runs``) score bitwise what each run scores alone.

The reference is ``evaluate_run``: each run alone, its model called on its own trajectories only,
so a row given to the wrong model, reference or start point shows; the stacked networks' forward
is checked against ``DynamicsModule.predict`` (``test_a_stacked_row_is_its_own_model``). Six tiny runs of one env
(helpers.configs.TINY_ENV, one epoch): two PGNN seeds and an FFNN (one stack of three members), a
projected model (a stack of its own), a residual model (its rigid-body prior in the loop) and two
baselines (rigid_body, constant).
"""

from __future__ import annotations

import copy
import itertools
import json
import pathlib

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


def test_networks_of_one_architecture_share_a_stack(sweep):
    from pgnn.modules.dynamics_module import DynamicsModule
    from pgnn.run_dir import RunDir

    nets = {}
    for name in ("pgnn0", "ffnn", "projected", "residual"):
        run = RunDir(sweep / name)
        nets[name] = DynamicsModule.load(str(run.checkpoint_file(run.read_results())))
    assert isinstance(nets["pgnn0"].net, MLP)
    assert stack_key(nets["pgnn0"]) == stack_key(nets["ffnn"]) != stack_key(nets["projected"])
    assert stack_key(nets["residual"]) is None  # its prior is MuJoCo's per state: called on its rows


def test_a_stacked_row_is_its_own_model(sweep):
    """One stacked call on rows of several members: each row as its model's ``DynamicsModule.predict``."""
    from pgnn.modules.dynamics_module import DynamicsModule
    from pgnn.modules.predictors import network_predictor
    from pgnn.run_dir import RunDir
    from pgnn.sim import build_scene

    names = ("pgnn0", "pgnn1", "ffnn")
    nets = [
        DynamicsModule.load(str(RunDir(sweep / n).checkpoint_file(RunDir(sweep / n).read_results()))) for n in names
    ]
    scene = build_scene(RunDir(sweep / "pgnn0").load_config().scenario.envs.flat_horizontal)
    rng = np.random.default_rng(0)
    b = 9
    q, qd, tau = (rng.normal(size=(b, 7)) for _ in range(3))
    u, phi = np.tile([0.0, 0.0, 1.0], (b, 1)), (rng.random(b) > 0.5).astype(float)
    contact = {"jc": rng.normal(size=(b, 3, 7)), "minv_a": rng.normal(size=(b, 7)), "jdot_qd": rng.normal(size=(b, 3))}
    models = np.array([2, 0, 1, 0, 2, 2, 1, 0, 0])
    stacked = lockstep_predictor(nets, scene)(q, qd, tau, u, phi, **contact, models=models, groups=models)
    one_by_one = per_model([network_predictor(n, scene) for n in nets])(
        q, qd, tau, u, phi, **contact, models=models, groups=models
    )
    np.testing.assert_allclose(stacked, one_by_one, rtol=1e-5, atol=1e-5 * np.abs(one_by_one).max())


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
    """More runs than ``LOCKSTEP_RUNS`` go in parts (memory): each run's scores are bitwise those alone."""
    alone, _ = both
    monkeypatch.setattr(rollouts, "LOCKSTEP_RUNS", 3)  # 7 runs: parts of 3, 3 and 1
    parts = {d.name: r for d, r in rollouts.evaluate_runs([sweep / name for name in RUNS], trajectories=2)}
    for name in RUNS:
        assert _without_wall_time(parts[name]) == _without_wall_time(alone[name]), name
