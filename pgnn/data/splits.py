"""Trajectory-level train/validation/test splits (pure functions).

Whole trajectories are held out, never parts of one: samples 10 ms apart along a trajectory are
near duplicates, so a test sample whose neighbours were trained on would measure interpolation.

The test trajectories of an environment depend only on its number of trajectories, the
test fraction and the data seed, never on the training seed or on the scenario, so every
run that tests on an environment sees the same test set. The data seed is a fold: seeds
``0 .. K-1`` (``K = n // n_test``, 10 at the paper's 10 %) take disjoint test sets, consecutive
slices of one permutation of the trajectories; seeds ``K .. 2K-1`` repeat this on a second
permutation, and so on. Seed 0 is the first slice of the first permutation.

An environment that a scenario tests on but does not train on (a transfer target) is tested on
all its trajectories: ``transfer_split``.

Two study variants keep this machinery and change one part. ``holdout="largest_radius"`` tests on
every circle of the environment's largest radius (``largest_radius_trajectories``) instead of a
random fold, so the test asks for extrapolation in radius, not interpolation between trained
circles. ``n_used`` trains and validates on only the first ``n_used`` of the non-test trajectories in
the validation draw's order, so smaller training sets are nested prefixes of one order and share the
test set; ``n_used`` equal to all of them is the default split.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from pgnn.errors import ConfigError
from pgnn.sim.circles import trajectory_radius

# Distinct streams of the data seed: the test draw never depends on the validation fraction.
_TEST_STREAM = 0
_VAL_STREAM = 1
HOLDOUTS = ("random", "largest_radius")  # how a trained-on env's test trajectories are chosen


@dataclasses.dataclass(frozen=True)
class Split:
    """Sorted trajectory indices of each part."""

    train: np.ndarray
    val: np.ndarray
    test: np.ndarray


def _check_seed(seed: int) -> int:
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise ConfigError(f"data.split_seed = {seed!r} is invalid: must be an integer >= 0 (a fold)")
    return int(seed)


def split_trajectories(
    n_trajectories: int,
    *,
    test_fraction: float = 0.1,
    val_fraction: float = 0.2,
    seed: int = 0,
    name: str = "env",
    need: tuple[str, ...] = ("train", "val", "test"),
    test: np.ndarray | None = None,
    n_used: int | None = None,
) -> Split:
    """Split trajectory indices ``0..n-1``: ``test_fraction`` to test, the rest ``1-val : val`` to train/val.

    The test set is fold ``seed`` (see the module docstring): folds ``0 .. n // n_test - 1`` have
    disjoint test sets. The validation draw also depends on ``seed``.

    Args:
        n_trajectories: Trajectories in the environment.
        test_fraction: Share of all trajectories held out for testing (paper: 0.1).
        val_fraction: Share of the remaining trajectories used for validation (paper: 0.2).
        seed: Data seed, the fold (``data.split_seed``), independent of the training seed.
        name: Environment name, for error messages.
        need: Parts that must not be empty.
        test: The test trajectories, chosen by the caller (``largest_radius_trajectories``); None:
            fold ``seed`` of ``test_fraction`` of them.
        n_used: Train and validate on only this many of the non-test trajectories (the first ones of
            the validation draw's order, ``round(val_fraction * n_used)`` of them, at least one, to
            validate); None: all of them (``data.train_trajectories``).

    Raises:
        ConfigError: A needed part would be empty, a fraction is outside [0, 1), the seed is
            not an integer >= 0, or ``n_used`` is not between 2 and the non-test trajectories.
    """
    for key, value in (("data.test_fraction", test_fraction), ("data.val_fraction", val_fraction)):
        if not 0.0 <= value < 1.0:
            raise ConfigError(f"{key} = {value} is invalid: must be in [0, 1)")
    seed = _check_seed(seed)
    n = int(n_trajectories)
    test = _test_fold(n, test_fraction, seed) if test is None else np.asarray(test, dtype=np.int64)
    train, val = _train_and_val(n, test, val_fraction=val_fraction, seed=seed, n_used=n_used, name=name)
    split = Split(train=np.sort(train), val=np.sort(val), test=np.sort(test))
    for part in need:
        if len(getattr(split, part)) == 0:
            raise ConfigError(
                f"{name}: n_trajectories = {n} with data.test_fraction = {test_fraction} and "
                f"data.val_fraction = {val_fraction} leaves an empty {part} set; allowed: settings that give "
                f"every needed part (train, val for training envs; test for test envs) at least one trajectory"
            )
    return split


def _test_fold(n: int, test_fraction: float, seed: int) -> np.ndarray:
    """Fold ``seed`` of ``test_fraction`` of ``0..n-1``: a slice of the permutation ``seed // n_folds``."""
    n_test = round(test_fraction * n)
    n_folds = max(n // n_test, 1) if n_test else 1
    permutation, fold = divmod(seed, n_folds)
    order = np.random.default_rng([permutation, _TEST_STREAM]).permutation(n)
    return np.asarray(order[fold * n_test : (fold + 1) * n_test], dtype=np.int64)


def _train_and_val(
    n: int, test: np.ndarray, *, val_fraction: float, seed: int, n_used: int | None, name: str
) -> tuple[np.ndarray, np.ndarray]:
    """The non-test trajectories drawn into (train, val) in the validation draw's order (``n_used``: its first)."""
    rest = np.setdiff1d(np.arange(n), test)
    order = np.random.default_rng([seed, _VAL_STREAM, n]).permutation(rest)
    if n_used is None:
        n_val = round(val_fraction * len(rest))
    else:
        if isinstance(n_used, bool) or int(n_used) != n_used or not 2 <= n_used <= len(rest):
            raise ConfigError(
                f"{name}: data.train_trajectories = {n_used!r} is invalid: allowed: an integer from 2 (one to "
                f"train, one to validate) to {len(rest)}, the trajectories not held out for testing, or null (all)"
            )
        order = order[: int(n_used)]
        n_val = max(round(val_fraction * int(n_used)), 1 if val_fraction > 0 else 0)
    return order[n_val:], order[:n_val]


def transfer_split(n_trajectories: int, *, name: str = "env") -> Split:
    """Every trajectory to test, none to train or validate: an environment the scenario does not train on.

    Args:
        n_trajectories: Trajectories in the environment.
        name: Environment name, for error messages.

    Raises:
        ConfigError: The environment has no trajectories.
    """
    n = int(n_trajectories)
    if n < 1:
        raise ConfigError(f"{name}: n_trajectories = {n} leaves an empty test set; allowed: at least 1")
    empty = np.arange(0)
    return Split(train=empty, val=empty.copy(), test=np.arange(n))


def largest_radius_trajectories(n_trajectories: int, radii, *, name: str = "env") -> np.ndarray:
    """Indices of the trajectories that trace the environment's largest circle radius.

    A trajectory's radius is the generator's (``pgnn.sim.circles.trajectory_radius``).

    Raises:
        ConfigError: fewer than two distinct radii (nothing would be left to train on).
    """
    radii = [float(r) for r in radii]
    if len(set(radii)) < 2:
        raise ConfigError(
            f"{name}: scenario.holdout = largest_radius needs at least two distinct radii in "
            f"env.circle.radii (got {radii}): the others are trained on"
        )
    largest = max(radii)
    return np.array([i for i in range(int(n_trajectories)) if trajectory_radius(radii, i) == largest], dtype=np.int64)
