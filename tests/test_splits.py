"""Trajectory splits, train-only statistics and in-memory batching."""

import pathlib

import numpy as np
import pytest
import torch
from helpers.configs import compose_train
from omegaconf import OmegaConf

import pgnn.data.datamodule as dm_mod
from pgnn.data.datamodule import ContactDataModule, TensorBatches
from pgnn.data.dataset import Dataset
from pgnn.data.splits import largest_radius_trajectories, split_trajectories, transfer_split
from pgnn.errors import ConfigError
from pgnn.training import build_datamodule, check_config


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


def test_fold_zero_is_the_first_slice_of_the_seed_zero_permutation():
    # the test set of data.split_seed=0 (every run so far) is what it was before folds
    expected = np.sort(np.random.default_rng([0, 0]).permutation(60)[:6])
    assert np.array_equal(split_trajectories(60, seed=0).test, expected)


def _assert_partition(s, n):
    parts = [set(s.train.tolist()), set(s.val.tolist()), set(s.test.tolist())]
    assert sum(len(p) for p in parts) == n and set().union(*parts) == set(range(n))
    assert all(parts)


@pytest.mark.parametrize("n", [60, 25, 7])
def test_folds_have_different_disjoint_test_sets_and_each_split_partitions(n):
    folds = [split_trajectories(n, seed=k, need=("train", "val", "test")) for k in range(5)]
    n_folds = n // len(folds[0].test)
    for s in folds:
        _assert_partition(s, n)
        assert len(s.test) == len(folds[0].test)
    tests = [frozenset(s.test.tolist()) for s in folds]
    assert len(set(tests)) == 5  # every fold a different test set
    if n_folds >= 5:  # disjoint as long as the permutation has 5 slices (n = 60: 10 folds of 6)
        assert all(not (a & b) for i, a in enumerate(tests) for b in tests[i + 1 :])
    # a full round of folds tests every trajectory at most once; the next round draws a new permutation
    first_round = [split_trajectories(n, seed=k).test for k in range(n_folds)]
    assert len(np.concatenate(first_round)) == len(np.unique(np.concatenate(first_round)))
    assert not np.array_equal(split_trajectories(n, seed=n_folds).test, folds[0].test)


@pytest.mark.parametrize("seed", [-1, 1.5, True])
def test_bad_split_seed_is_a_config_error(seed):
    with pytest.raises(ConfigError, match=r"data\.split_seed"):
        split_trajectories(60, seed=seed)


def test_transfer_split_tests_every_trajectory():
    s = transfer_split(7, name="env x")
    assert np.array_equal(s.test, np.arange(7)) and len(s.train) == len(s.val) == 0
    with pytest.raises(ConfigError, match="env x: n_trajectories = 0"):
        transfer_split(0, name="env x")


def test_same_test_trajectories_across_seeds_and_scenarios():
    flat = build_datamodule(compose_train("scenario=flat", "seed=0"))
    flat_seed2 = build_datamodule(compose_train("scenario=flat", "seed=2"))
    everything = build_datamodule(compose_train("scenario=all"))
    incline_to_flat = build_datamodule(compose_train("scenario=incline_to_flat"))
    incline = build_datamodule(compose_train("scenario=incline"))
    flat_to_incline = build_datamodule(compose_train("scenario=flat_to_incline"))
    ref = flat.splits["flat_horizontal"].test
    for other in (flat_seed2, everything):
        assert np.array_equal(other.splits["flat_horizontal"].test, ref)
    # an env the scenario does not train on is tested on every trajectory
    assert np.array_equal(incline_to_flat.splits["flat_horizontal"].test, np.arange(60))
    assert np.array_equal(flat_to_incline.splits["incline_horizontal"].test, np.arange(60))
    assert incline_to_flat.train_envs == ["incline_horizontal"] and incline_to_flat.test_envs == ["flat_horizontal"]
    # a trained-on env keeps its split in a transfer scenario: the same training data as on its own
    for part in ("train", "val", "test"):
        assert np.array_equal(
            getattr(flat_to_incline.splits["flat_horizontal"], part), getattr(flat.splits["flat_horizontal"], part)
        )
    assert not np.array_equal(incline.splits["incline_horizontal"].test, np.arange(60))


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
        "minv_a": rng.normal(size=(n, 7)),
        "traj": traj.astype(float),
        "t": np.tile(np.arange(per_traj) * 0.01, n_traj),
    }
    return Dataset(arrays=arrays, path=pathlib.Path("/nonexistent"), meta={}, hash="fake")


def test_statistics_come_from_train_trajectories_only(monkeypatch):
    data = _fake_dataset()
    monkeypatch.setattr(dm_mod, "load_dataset", lambda env_cfg, **kw: data)
    cfg = compose_train("scenario=flat", "scenario.envs.flat_horizontal.n_trajectories=10")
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
    assert set(dm.parts["train"]) == {"x", "y", "phi", "u", "jc", "jdot_qd", "minv_a"}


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


def test_config_checks_reject_a_bad_batch_size_and_the_datamodule_an_unknown_env():
    with pytest.raises(ConfigError, match=r"data\.batch_size = 0"):  # checked once, before the data module is built
        check_config(compose_train("data.batch_size=0"))
    cfg = compose_train()
    with pytest.raises(ConfigError, match=r"not in scenario\.envs"):
        ContactDataModule(envs=cfg.scenario.envs, train=["moon"], test=["flat_horizontal"])


def test_folds_change_only_the_split_seed_and_the_test_trajectories():
    base = OmegaConf.to_container(compose_train("scenario=flat"))
    tests = []
    for fold in range(5):
        cfg = compose_train("scenario=flat", f"data.split_seed={fold}")
        plain = OmegaConf.to_container(cfg)
        assert plain["data"].pop("split_seed") == fold
        assert plain == {**base, "data": {k: v for k, v in base["data"].items() if k != "split_seed"}}
        split = build_datamodule(cfg).splits["flat_horizontal"]
        _assert_partition(split, 60)
        tests.append(frozenset(split.test.tolist()))
    assert len(set(tests)) == 5 and all(not (a & b) for i, a in enumerate(tests) for b in tests[i + 1 :])


def _set_up_beside_flat(monkeypatch, scenario: str):
    """Data modules of ``scenario`` and of ``flat``, set up on fake 10-trajectory flat and 45° datasets."""
    datasets = {"flat_horizontal": _fake_dataset(), "incline_horizontal": _fake_dataset(offset=1.0)}
    monkeypatch.setattr(dm_mod, "load_dataset", lambda env_cfg, **kw: datasets[env_cfg.name])
    tiny = [f"scenario.envs.{env}.n_trajectories=10" for env in datasets]
    modules = (
        build_datamodule(compose_train(f"scenario={scenario}", *tiny)),
        build_datamodule(compose_train("scenario=flat", tiny[0])),
    )
    for module in modules:
        module.setup()
    return modules


def test_transfer_target_is_tested_on_all_its_trajectories(monkeypatch):
    transfer, own = _set_up_beside_flat(monkeypatch, "flat_to_incline")
    assert np.array_equal(transfer.splits["incline_horizontal"].test, np.arange(10))
    incline_id = transfer.env_names.index("incline_horizontal")
    assert set(transfer.parts["test"]["traj"].tolist()) == {incline_id * 1_000_000 + t for t in range(10)}
    assert transfer.parts["test"]["x"].shape[0] == 10 * 5  # every row of every incline trajectory
    # the flat env trains on the same trajectories as in scenario=flat, and flat's own test part is unchanged
    assert np.array_equal(transfer.splits["flat_horizontal"].train, own.splits["flat_horizontal"].train)
    assert own.splits["flat_horizontal"].test.tolist() == split_trajectories(10).test.tolist()
    assert set((own.parts["test"]["traj"] % 1_000_000).tolist()) == set(own.splits["flat_horizontal"].test.tolist())
    torch.testing.assert_close(transfer.normaliser.x_mean, own.normaliser.x_mean)


@pytest.mark.parametrize(
    ("scenario", "env", "radii_count", "largest_index"),
    [("flat_radius", "flat_horizontal", 3, 2), ("incline_radius", "incline_horizontal", 4, 3)],
)
def test_largest_radius_holdout_tests_every_circle_of_the_largest_radius(scenario, env, radii_count, largest_index):
    from pgnn.sim.circles import sample_circles
    from pgnn.sim.plane import Plane

    cfg = compose_train(f"scenario={scenario}")
    split = build_datamodule(cfg).splits[env]
    _assert_partition(split, 60)
    # hand-worked: radii cycle by index, so the largest radius is index i % radii_count == largest_index
    assert split.test.tolist() == [i for i in range(60) if i % radii_count == largest_index]
    env_cfg = cfg.scenario.envs[env]
    plane = Plane.from_config(env_cfg.plane)
    circles = sample_circles(env_cfg.circle, plane=plane, n_trajectories=60, seed=env_cfg.seed)
    radius = {c.index: c.radius for c in circles}  # the generator's own radius of each trajectory
    assert {radius[i] for i in split.test} == {max(env_cfg.circle.radii)}
    assert max(radius[i] for i in [*split.train, *split.val]) < max(env_cfg.circle.radii)
    assert len(split.val) == round(0.2 * (60 - len(split.test)))


def test_largest_radius_holdout_needs_two_radii():
    with pytest.raises(ConfigError, match="at least two distinct radii"):
        largest_radius_trajectories(10, [0.05, 0.05])
    with pytest.raises(ConfigError, match=r"scenario\.holdout"):
        build_datamodule(compose_train("scenario=flat", "+scenario.holdout=smallest"))


def test_train_trajectories_are_nested_subsets_with_the_same_test_set():
    full = split_trajectories(60)
    used = {}
    for n in (2, 5, 10, 20, 54):
        s = split_trajectories(60, n_used=n)
        assert np.array_equal(s.test, full.test)
        # hand-worked sizes: round(0.2 n) validation trajectories, at least one
        assert (len(s.train), len(s.val)) == {2: (1, 1), 5: (4, 1), 10: (8, 2), 20: (16, 4), 54: (43, 11)}[n]
        assert not set(s.train) & set(s.val) and not (set(s.train) | set(s.val)) & set(s.test)
        used[n] = set(s.train) | set(s.val)
    assert used[2] < used[5] < used[10] < used[20] < used[54]  # nested
    all_of_them = split_trajectories(60, n_used=54)  # all non-test trajectories: the default split
    assert np.array_equal(all_of_them.train, full.train) and np.array_equal(all_of_them.val, full.val)
    for bad in (1, 55, 2.5, True):
        with pytest.raises(ConfigError, match=r"data\.train_trajectories"):
            split_trajectories(60, n_used=bad)


def test_train_trajectories_limit_the_trained_envs_only():
    dm = build_datamodule(compose_train("scenario=flat_to_incline", "data.train_trajectories=5"))
    flat, incline = dm.splits["flat_horizontal"], dm.splits["incline_horizontal"]
    assert len(flat.train) + len(flat.val) == 5 and len(flat.test) == 6
    assert np.array_equal(incline.test, np.arange(60))  # the transfer target keeps every trajectory


def test_and_transfer_scenario_trains_as_its_plane_and_tests_on_both(monkeypatch):
    both, own = _set_up_beside_flat(monkeypatch, "flat_and_transfer")
    for part in ("train", "val"):  # the same training data, row for row
        for key in ("x", "y"):
            torch.testing.assert_close(both.parts[part][key], own.parts[part][key], rtol=0, atol=0)
    flat_id, incline_id = (both.env_names.index(e) for e in ("flat_horizontal", "incline_horizontal"))
    tested = set(both.parts["test"]["traj"].tolist())
    assert tested == {flat_id * 1_000_000 + t for t in own.splits["flat_horizontal"].test} | {
        incline_id * 1_000_000 + t for t in range(10)
    }


def test_a_groups_batches_hold_each_members_own_rows_with_every_trailing_dimension():
    n = 37
    t = {
        "x": torch.arange(n * 5, dtype=torch.float32).reshape(n, 5),
        "jc": torch.arange(n * 21, dtype=torch.float32).reshape(n, 3, 7) / 7,
        "phi": torch.arange(n, dtype=torch.float32) % 2,
    }
    seeds = [3, 11, 0]
    group = list(TensorBatches(t, batch_size=8, member_seeds=seeds, epoch_fn=lambda: 2))
    for k, seed in enumerate(seeds):
        alone = list(TensorBatches(t, batch_size=8, member_seeds=[seed], epoch_fn=lambda: 2))
        for b_group, b_alone in zip(group, alone, strict=True):
            for key, value in b_group.items():
                assert value.shape == (3, *b_alone[key].shape[1:]) and value.is_contiguous()
                rows = (b_alone["x"][0, :, 0] / 5).long()  # x's first column names the row
                assert torch.equal(value[k], t[key][rows]) and torch.equal(value[k], b_alone[key][0])
