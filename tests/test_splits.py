"""Trajectory splits, train-only statistics and in-memory batching."""

import pathlib

import numpy as np
import pytest
import torch
from hydra import compose, initialize

import pgnn.data.datamodule as dm_mod
from pgnn.data.datamodule import ContactDataModule, TensorBatches
from pgnn.data.dataset import Dataset
from pgnn.data.splits import split_trajectories
from pgnn.errors import ConfigError
from pgnn.train import build_datamodule


def test_split_disjoint_complete_and_sized():
    s = split_trajectories(60, test_fraction=0.1, val_fraction=0.2, seed=0)
    parts = [set(s.train), set(s.val), set(s.test)]
    assert (len(s.test), len(s.val), len(s.train)) == (6, 11, 43)
    assert not (parts[0] & parts[1]) and not (parts[0] & parts[2]) and not (parts[1] & parts[2])
    assert parts[0] | parts[1] | parts[2] == set(range(60))


def test_test_set_depends_only_on_data_seed():
    base = split_trajectories(60, seed=0).test
    assert np.array_equal(split_trajectories(60, seed=0, val_fraction=0.3).test, base)
    assert not np.array_equal(split_trajectories(60, seed=1).test, base)


@pytest.mark.parametrize(
    "n, kwargs, part", [(3, {}, "test"), (10, {"val_fraction": 0.0}, "val"), (2, {"test_fraction": 0.5}, "val")]
)
def test_empty_part_is_a_config_error(n, kwargs, part):
    with pytest.raises(ConfigError, match=f"empty {part} set"):
        split_trajectories(n, **kwargs)


def test_test_only_env_needs_only_test():
    s = split_trajectories(10, val_fraction=0.0, need=("test",))
    assert len(s.test) == 1


def _compose(*overrides):
    with initialize(version_base="1.3", config_path="../conf"):
        return compose("train", overrides=list(overrides))


def test_same_test_trajectories_across_seeds_and_scenarios():
    flat = build_datamodule(_compose("scenario=flat", "seed=0"))
    flat_seed2 = build_datamodule(_compose("scenario=flat", "seed=2"))
    everything = build_datamodule(_compose("scenario=all"))
    incline_to_flat = build_datamodule(_compose("scenario=incline_to_flat"))
    incline = build_datamodule(_compose("scenario=incline"))
    flat_to_incline = build_datamodule(_compose("scenario=flat_to_incline"))
    ref = flat.splits["flat_horizontal"].test
    for other in (flat_seed2, everything, incline_to_flat):
        assert np.array_equal(other.splits["flat_horizontal"].test, ref)
    assert np.array_equal(flat_to_incline.splits["incline_horizontal"].test, incline.splits["incline_horizontal"].test)
    assert incline_to_flat.train_envs == ["incline_horizontal"] and incline_to_flat.test_envs == ["flat_horizontal"]


def _fake_dataset(n_traj=10, per_traj=5, offset=0.0):
    rng = np.random.default_rng(0)
    n = n_traj * per_traj
    traj = np.repeat(np.arange(n_traj), per_traj)
    arrays = {
        "q": rng.normal(size=(n, 7)) + traj[:, None] * 10.0 + offset,  # trajectory-dependent means
        "qd": rng.normal(size=(n, 7)),
        "tau": rng.normal(size=(n, 7)),
        "qdd": rng.normal(size=(n, 7)) + traj[:, None],
        "phi": (rng.random(n) > 0.5).astype(float),
        "u": np.tile([0.0, 0.0, 1.0], (n, 1)),
        "jc": rng.normal(size=(n, 3, 7)),
        "jdot_qd": rng.normal(size=(n, 3)),
        "traj": traj.astype(float),
        "t": np.tile(np.arange(per_traj) * 0.01, n_traj),
    }
    return Dataset(arrays=arrays, path=pathlib.Path("/nonexistent"), meta={}, hash="fake")


def test_statistics_come_from_train_trajectories_only(monkeypatch):
    data = _fake_dataset()
    monkeypatch.setattr(dm_mod, "load_dataset", lambda env_cfg, **kw: data)
    cfg = _compose("scenario=flat", "scenario.envs.flat_horizontal.n_trajectories=10")
    dm = build_datamodule(cfg)
    dm.setup()
    split = dm.splits["flat_horizontal"]
    train_rows = np.isin(data.arrays["traj"], split.train)
    q_train = data.arrays["q"][train_rows]
    torch.testing.assert_close(dm.normaliser.x_mean[:7], torch.from_numpy(q_train.mean(0)).float())
    torch.testing.assert_close(dm.normaliser.x_std[:7], torch.from_numpy(q_train.std(0)).float())
    torch.testing.assert_close(dm.normaliser.y_mean, torch.from_numpy(data.arrays["qdd"][train_rows].mean(0)).float())
    # u_x, u_y are constant 0: only centred, not divided by 0
    assert dm.normaliser.x_std[21].item() == 1.0 and torch.isfinite(dm.parts["train"]["x"]).all()
    # standardised train inputs have zero mean, unit variance; test inputs do not (other trajectories)
    assert dm.parts["train"]["x"][:, :7].mean(0).abs().max() < 1e-4
    # each part holds exactly its trajectories
    for part, ids in (("val", split.val), ("test", split.test)):
        assert set((dm.parts[part]["traj"] % 1_000_000).tolist()) == set(ids.tolist())
    assert dm.parts["train"]["x"].shape == (len(split.train) * 5, 25)
    assert set(dm.parts["train"]) == {"x", "y", "phi", "u", "jc", "jdot_qd"}


def test_tensor_batches_slice_and_shuffle_per_epoch():
    t = {"a": torch.arange(10), "b": torch.arange(10) * 2}
    epoch = {"e": 0}
    batches = TensorBatches(t, batch_size=4, member_seeds=[3], epoch_fn=lambda: epoch["e"])
    assert len(batches) == 3
    first = list(batches)
    assert [b["a"].shape for b in first] == [(1, 4), (1, 4), (1, 2)]  # (members, rows)
    flat = torch.cat([b["a"][0] for b in first])
    assert sorted(flat.tolist()) == list(range(10))
    assert all((b["b"] == 2 * b["a"]).all() for b in first)  # rows stay aligned across tensors
    assert torch.equal(flat, torch.cat([b["a"][0] for b in batches]))  # same epoch -> same order
    epoch["e"] = 1
    assert not torch.equal(flat, torch.cat([b["a"][0] for b in batches]))
    ordered = TensorBatches(t, batch_size=4)
    assert torch.equal(torch.cat([b["a"] for b in ordered]), torch.arange(10))


def test_datamodule_rejects_bad_batch_size_and_unknown_env():
    cfg = _compose()
    with pytest.raises(ConfigError, match=r"data\.batch_size = 0"):
        ContactDataModule(envs=cfg.scenario.envs, train=["flat_horizontal"], test=["flat_horizontal"], batch_size=0)
    with pytest.raises(ConfigError, match=r"not in scenario\.envs"):
        ContactDataModule(envs=cfg.scenario.envs, train=["moon"], test=["flat_horizontal"])
