"""LightningDataModule of a scenario: which environments it trains on and which it tests on.

Test sets: an environment that the scenario trains on and tests on keeps its held-out test
trajectories (``data.test_fraction`` of them, fold ``data.split_seed``: ``pgnn.data.splits``); an
environment that it only tests on (the target of a transfer scenario, e.g. the 45 degree plane in
``flat_to_incline``) was never seen in training, so all its trajectories are its test set.

Everything lives in memory as tensors on the training device; a batch is a slice of a
once-per-epoch shuffled copy, so there is no per-sample Python collation.

Standardisation: all 25 inputs (q, qd, tau, u, phi) and the 7 targets are standardised with
the training split's mean and std (paper 5.1: inputs at zero mean, unit variance), phi and u
included, so the network sees one consistent scale; a column that is constant in training
(e.g. u_x on a flat plane) is only centred. The penalty fields (phi, u, J_c, J̇_c q̇) stay in
physical units, and L_IMP is computed on the de-standardised prediction.

With a rigid-body ``prior`` (the structured models, ``pgnn.modules.structure``) every sample also
carries the prior's q̈ at its (q, q̇, τ), ``prior_qdd``, and ``minv_jct = M_prior⁻¹ J_cᵀ``,
computed once here in the sample's own scene with ``model.prior.error`` (``pgnn.sim.prior``).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterator, Mapping, Sequence

import lightning.pytorch as L
import numpy as np
import torch
from omegaconf import DictConfig
from torch import Tensor

from pgnn.data.dataset import Dataset, load_dataset, validate_env_config
from pgnn.data.splits import HOLDOUTS, Split, largest_radius_trajectories, split_trajectories, transfer_split
from pgnn.errors import ConfigError
from pgnn.modules.normaliser import Normaliser
from pgnn.modules.structure import PRIOR_FIELDS
from pgnn.sim import Scene, build_scene
from pgnn.sim.authority import tip_jacobians
from pgnn.sim.prior import rigid_body_prior

INPUT_FIELDS = ("q", "qd", "tau", "u", "phi")  # network input, in this order: 3n + 4 = 25 columns
TARGET_FIELD = "qdd"
# carried in every batch for L_IMP and the projection (physical units)
PENALTY_FIELDS = ("phi", "u", "jc", "jdot_qd", "minv_a")
EVAL_FIELDS = ("traj", "t", "env")  # carried in validation/test batches for per-trajectory metrics
# Carried in test batches alone, in float64: the tip's translational Jacobian of every row (``tip_jacobian``).
TEST_FIELDS = ("j_tip",)
# Carried for a structured model: the tip's signed distance to the plane (m) and normal velocity uᵀJ_c q̇ (m/s),
# which the wall reads (pgnn.modules.wall); float64, so a row at the floor compares with it exactly.
WALL_FIELDS = ("tip_dist", "tip_vn")


class TensorBatches:
    """Iterable of dict batches sliced from in-memory tensors that share their first dimension.

    Without ``member_seeds`` the rows come in order, ``(rows, ...)`` per batch (validation, test).
    With ``member_seeds`` each member of a group gets its own shuffled copy each epoch, permuted by
    a generator seeded from ``(seed, epoch)``, and a batch holds every member's next rows,
    ``(K, rows, ...)``: member ``k``'s sequence is the one a run alone with seed ``member_seeds[k]``
    sees. The order is reproducible and survives resuming; the epoch is read from ``epoch_fn``
    when iteration starts (the data module passes the trainer's epoch).

    Args:
        tensors: Name -> (N, ...) tensor.
        batch_size: Rows per batch (per member); the last batch may be smaller.
        member_seeds: Each member's shuffling seed (None: no shuffling, no member dimension).
        epoch_fn: Returns the current epoch (default: always 0).
    """

    def __init__(
        self,
        tensors: Mapping[str, Tensor],
        *,
        batch_size: int,
        member_seeds: Sequence[int] | None = None,
        epoch_fn: Callable[[], int] | None = None,
    ) -> None:
        sizes = {v.shape[0] for v in tensors.values()}
        if len(sizes) != 1:
            raise ValueError(f"tensors differ in length: { {k: v.shape[0] for k, v in tensors.items()} }")
        self.tensors = dict(tensors)
        self.n = sizes.pop()
        self.batch_size = int(batch_size)
        self.member_seeds = None if member_seeds is None else [int(s) for s in member_seeds]
        self.epoch_fn = epoch_fn or (lambda: 0)

    def __len__(self) -> int:
        return math.ceil(self.n / self.batch_size)

    def permutations(self, epoch: int) -> Tensor:
        """(K, N) each member's row order in ``epoch``."""
        assert self.member_seeds is not None
        return torch.stack(
            [
                torch.randperm(self.n, generator=torch.Generator().manual_seed(seed * 1_000_003 + int(epoch)))
                for seed in self.member_seeds
            ]
        )

    def __iter__(self) -> Iterator[dict[str, Tensor]]:
        data = self.tensors
        if self.member_seeds is None:
            for start in range(0, self.n, self.batch_size):
                yield {k: v[start : start + self.batch_size] for k, v in data.items()}
            return
        device = next(iter(data.values())).device
        perms = self.permutations(int(self.epoch_fn())).to(device)
        for start in range(0, self.n, self.batch_size):
            rows = perms[:, start : start + self.batch_size]  # (K, rows)
            flat = rows.reshape(-1)  # index_select copies whole rows: several times faster than v[rows] here
            yield {k: v.index_select(0, flat).unflatten(0, rows.shape) for k, v in data.items()}


class ContactDataModule(L.LightningDataModule):
    """Train/validation data from ``train`` environments and test data from ``test`` environments.

    Args:
        envs: Environment name -> composed ``env`` config node (``scenario.envs``).
        train: Names of the environments trained and validated on (their non-test trajectories).
        test: Names of the environments tested on: their held-out test trajectories if they are
            also in ``train``, else all their trajectories.
        data_dir: Dataset cache root (``paths.data_dir``).
        workers: Processes for generating a missing dataset.
        batch_size: Training batch size (paper: 16).
        eval_batch_size: Validation/test batch size (affects speed only).
        split_seed: Data seed (fold) of the trajectory split; independent of the training seed.
        test_fraction: Share of each trained-on environment's trajectories held out for testing.
        val_fraction: Share of the remaining trajectories used for validation.
        holdout: How a trained-on env's test trajectories are chosen: ``random`` (fold ``split_seed``
            of ``test_fraction`` of them) or ``largest_radius`` (every circle of its largest radius).
        train_trajectories: Train and validate on only this many of each trained-on env's non-test
            trajectories (nested subsets, same test set); None: all of them.
        shuffle_seeds: Per-epoch shuffling seed of each member of the group trained (the training
            seeds; one for a single run). Settable before each fit.
        steps_per_block: Training minibatches handed to the module at once (it steps through
            them one by one); amortises the per-step framework cost, changes no result.
        prior: ``{"error": ε, "seed": s}``: give every sample the rigid-body prior's terms
            (``PRIOR_FIELDS``) for a structured model; None: none.
    """

    def __init__(
        self,
        *,
        envs: Mapping[str, DictConfig],
        train: Sequence[str],
        test: Sequence[str],
        data_dir: str | os.PathLike | None = None,
        workers: int = 1,
        batch_size: int = 16,
        eval_batch_size: int = 8192,
        split_seed: int = 0,
        test_fraction: float = 0.1,
        val_fraction: float = 0.2,
        holdout: str = "random",
        train_trajectories: int | None = None,
        shuffle_seeds: Sequence[int] = (0,),
        steps_per_block: int = 1,
        prior: Mapping[str, float] | None = None,
    ) -> None:
        super().__init__()
        _check_scenario(envs, train, test, holdout=holdout, workers=workers)
        self.envs = dict(envs)
        self.train_envs = list(train)
        self.test_envs = list(test)
        self.data_dir = data_dir
        self.workers = int(workers)
        self.batch_size = int(batch_size)
        self.eval_batch_size = int(eval_batch_size)
        self.shuffle_seeds = [int(seed) for seed in shuffle_seeds]
        self.steps_per_block = int(steps_per_block)
        self.prior = None if prior is None else {"error": float(prior["error"]), "seed": int(prior["seed"])}
        self._scenes: dict = {}  # env name -> its compiled scene, for the prior's terms and the tip's Jacobian
        self.env_names = list(dict.fromkeys([*self.train_envs, *self.test_envs]))
        # Split before loading anything, so a bad split is reported before data generation or training.
        self.splits: dict[str, Split] = {
            name: self._split(
                name,
                holdout=holdout,
                test_fraction=test_fraction,
                val_fraction=val_fraction,
                split_seed=split_seed,
                train_trajectories=train_trajectories,
            )
            for name in self.env_names
        }
        self.datasets: dict[str, Dataset] = {}
        self.parts: dict[str, dict[str, Tensor]] = {}
        self.normaliser: Normaliser | None = None

    def _split(
        self,
        name: str,
        *,
        holdout: str,
        test_fraction: float,
        val_fraction: float,
        split_seed: int,
        train_trajectories: int | None,
    ) -> Split:
        """Env ``name``'s trajectory split: all to test when unseen in training, else its held-out fold."""
        n_trajectories = int(self.envs[name].n_trajectories)
        if name not in self.train_envs:  # unseen in training: every trajectory is a test trajectory
            return transfer_split(n_trajectories, name=f"env {name}")
        held_out = None
        if holdout == "largest_radius":
            held_out = largest_radius_trajectories(n_trajectories, self.envs[name].circle.radii, name=f"env {name}")
        return split_trajectories(
            n_trajectories,
            test_fraction=test_fraction,
            val_fraction=val_fraction,
            seed=split_seed,
            name=f"env {name}",
            need=("train", "val", "test") if name in self.test_envs else ("train", "val"),
            test=held_out,
            n_used=train_trajectories,
        )

    @property
    def hashes(self) -> dict[str, str]:
        """Environment name -> dataset config hash (after ``setup``)."""
        return {name: ds.hash for name, ds in self.datasets.items()}

    def prepare_data(self) -> None:
        for name in self.env_names:
            load_dataset(self.envs[name], data_dir=self.data_dir, workers=self.workers)

    def setup(self, stage: str | None = None) -> None:
        if self.parts:  # idempotent: pgnn.training sets up early to hand the statistics to the module
            return
        for name in self.env_names:
            self.datasets[name] = load_dataset(self.envs[name], data_dir=self.data_dir, workers=self.workers)
        raw = {
            "train": [self._rows(name, self.splits[name].train) for name in self.train_envs],
            "val": [self._rows(name, self.splits[name].val) for name in self.train_envs],
            "test": [self._rows(name, self.splits[name].test, tip=True) for name in self.test_envs],
        }
        raw = {part: {k: np.concatenate([r[k] for r in rows]) for k in rows[0]} for part, rows in raw.items()}
        x_train = torch.from_numpy(raw["train"]["x"])
        y_train = torch.from_numpy(raw["train"]["y"])
        self.normaliser = Normaliser(x_train.shape[1], y_train.shape[1], prior=self.prior is not None)
        self.normaliser.fit(x_train, y_train)
        if self.prior is not None:
            train = {k: torch.from_numpy(raw["train"][k]) for k in ("y", *PRIOR_FIELDS, "jc", "u", "phi")}
            self.normaliser.fit_prior(*train.values(), tip_dist=torch.from_numpy(raw["train"]["tip_dist"]))
        for part, arrays in raw.items():
            tensors = {k: torch.from_numpy(v) for k, v in arrays.items()}
            tensors["x"] = self.normaliser.normalise_x(tensors["x"])
            tensors["y"] = self.normaliser.normalise_y(tensors["y"])
            keep = ("x", "y", *PENALTY_FIELDS) + (EVAL_FIELDS if part != "train" else ())
            keep += TEST_FIELDS if part == "test" else ()
            keep += PRIOR_FIELDS if self.prior is not None else ()
            keep += WALL_FIELDS if self.prior is not None and part != "train" else ()  # the wall never acts there
            dtypes = {"traj": torch.long, "env": torch.long, "j_tip": torch.float64}
            dtypes.update({f: torch.float64 for f in WALL_FIELDS})
            self.parts[part] = {k: v.to(dtypes.get(k, torch.float32)) for k, v in tensors.items() if k in keep}

    def _rows(self, name: str, trajectories: np.ndarray, *, tip: bool = False) -> dict[str, np.ndarray]:
        a = self.datasets[name].arrays
        traj = a["traj"].astype(np.int64)
        n_stored = int(traj.max()) + 1 if traj.size else 0
        if n_stored != int(self.envs[name].n_trajectories):
            raise ConfigError(
                f"env {name}: dataset has {n_stored} trajectories, config says n_trajectories = "
                f"{self.envs[name].n_trajectories}"
            )
        mask = np.isin(traj, trajectories)
        rows = {
            "x": np.concatenate([a[f][mask].reshape(mask.sum(), -1) for f in INPUT_FIELDS], axis=1),
            "y": a[TARGET_FIELD][mask],
            **{f: a[f][mask] for f in PENALTY_FIELDS},
            "t": a["t"][mask],
            "env": np.full(int(mask.sum()), self.env_names.index(name), dtype=np.int64),
        }
        # Globally unique trajectory ids: env index * 10^6 + trajectory index.
        rows["traj"] = self.env_names.index(name) * 1_000_000 + traj[mask]
        if self.prior is not None:
            rows.update(self._prior_terms(name, a["q"][mask], a["qd"][mask], a["tau"][mask], a["jc"][mask]))
            rows["tip_dist"] = a["tip_dist"][mask]
            rows["tip_vn"] = np.einsum("bi,bij,bj->b", a["u"][mask], a["jc"][mask], a["qd"][mask])
        if tip:
            rows["j_tip"] = self._tip_jacobian(name, a["q"][mask], a["phi"][mask], a["jc"][mask])
        return rows

    def scene(self, name: str) -> Scene:
        """Env ``name``'s compiled scene, built once per data module: for its prior's terms and tip Jacobians, and
        for what its users evaluate in that env (the baselines, the control metrics, the rollouts)."""
        if name not in self._scenes:  # one scene (and so one cached prior, rigid_body_prior) per env
            self._scenes[name] = build_scene(self.envs[name])
        return self._scenes[name]

    def _tip_jacobian(self, name: str, q: np.ndarray, phi: np.ndarray, jc: np.ndarray) -> np.ndarray:
        """The tip's translational Jacobian (N, 3, n) of env ``name`` at these samples, float64.

        In contact the recorded J_c as the batches carry it (float32), so the tip's acceleration error in
        contact is the one the penalty sees; where the tip is free (J_c is recorded as zero) MuJoCo's own
        (``pgnn.sim.authority.tip_jacobians``), so ``tip_acc_rms`` is defined on every test set.
        """
        j_tip = jc.astype(np.float32).astype(np.float64)
        free = phi.astype(np.float32) < 0.5  # the batches' phi, as every metric reads it
        if free.any():
            j_tip[free] = tip_jacobians(self.scene(name), q[free])
        return j_tip

    def _prior_terms(self, name: str, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, jc: np.ndarray) -> dict:
        """``prior_qdd`` (N, n) and ``minv_jct`` (N, n, 3) of env ``name``'s prior at these samples (float64)."""
        prior = rigid_body_prior(self.scene(name), error=self.prior["error"], seed=self.prior["seed"])
        minv, h = prior.terms(q, qd)
        return {
            "prior_qdd": np.einsum("bij,bj->bi", minv, tau + h),
            "minv_jct": np.matmul(minv, np.swapaxes(jc, 1, 2)),
        }

    def _device(self) -> torch.device:
        trainer = getattr(self, "trainer", None)
        return trainer.strategy.root_device if trainer is not None else torch.device("cpu")

    def _batches(self, part: str, *, batch_size: int, shuffle: bool) -> TensorBatches:
        self.setup()
        device = self._device()
        tensors = {k: v.to(device) for k, v in self.parts[part].items()}
        trainer = getattr(self, "trainer", None)
        epoch_fn = (lambda: trainer.current_epoch) if trainer is not None else None
        seeds = self.shuffle_seeds if shuffle else None
        return TensorBatches(tensors, batch_size=batch_size, member_seeds=seeds, epoch_fn=epoch_fn)

    def train_dataloader(self) -> TensorBatches:
        """Blocks of ``steps_per_block`` minibatches per member, ``(K, rows, ...)``."""
        return self._batches("train", batch_size=self.batch_size * self.steps_per_block, shuffle=True)

    def val_dataloader(self) -> TensorBatches:
        return self._batches("val", batch_size=self.eval_batch_size, shuffle=False)

    def test_dataloader(self) -> TensorBatches:
        return self._batches("test", batch_size=self.eval_batch_size, shuffle=False)


def _check_scenario(
    envs: Mapping[str, DictConfig], train: Sequence[str], test: Sequence[str], *, holdout: str, workers: int
) -> None:
    """The scenario's env names and holdout, and every generation setting of its envs, before any long work.

    The batch sizes and ``workers`` themselves are checked with the rest of the training config
    (``pgnn.training.check_config``), before this module is built.
    """
    if holdout not in HOLDOUTS:
        raise ConfigError(f"scenario.holdout = {holdout!r} is invalid; allowed: {', '.join(HOLDOUTS)}")
    if not train or not test:
        raise ConfigError(f"scenario.train = {list(train)}, scenario.test = {list(test)}: both must be non-empty")
    for name in [*train, *test]:
        if name not in envs:
            raise ConfigError(f"scenario names env {name!r}, which is not in scenario.envs; allowed: {sorted(envs)}")
    for name in dict.fromkeys([*train, *test]):
        validate_env_config(envs[name], workers=int(workers), key_prefix=f"scenario.envs.{name}")
