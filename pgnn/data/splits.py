"""Trajectory-level train/validation/test splits (pure functions).

The test trajectories of an environment depend only on its number of trajectories, the
test fraction and the data seed, never on the training seed or on the scenario, so every
run that tests on an environment sees the same test set.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from pgnn.errors import ConfigError

# Distinct streams of the data seed: the test draw never depends on the validation fraction.
_TEST_STREAM = 0
_VAL_STREAM = 1


@dataclasses.dataclass(frozen=True)
class Split:
    """Sorted trajectory indices of each part."""

    train: np.ndarray
    val: np.ndarray
    test: np.ndarray


def split_trajectories(
    n_trajectories: int,
    *,
    test_fraction: float = 0.1,
    val_fraction: float = 0.2,
    seed: int = 0,
    name: str = "env",
    need: tuple[str, ...] = ("train", "val", "test"),
) -> Split:
    """Split trajectory indices ``0..n-1``: ``test_fraction`` to test, the rest ``1-val : val`` to train/val.

    Args:
        n_trajectories: Trajectories in the environment.
        test_fraction: Share of all trajectories held out for testing (paper: 0.1).
        val_fraction: Share of the remaining trajectories used for validation (paper: 0.2).
        seed: Data seed (``data.split_seed``), independent of the training seed.
        name: Environment name, for error messages.
        need: Parts that must not be empty (a test-only environment needs only ``test``).

    Raises:
        ConfigError: A needed part would be empty, or a fraction is outside [0, 1).
    """
    for key, value in (("data.test_fraction", test_fraction), ("data.val_fraction", val_fraction)):
        if not 0.0 <= value < 1.0:
            raise ConfigError(f"{key} = {value} is invalid: must be in [0, 1)")
    n = int(n_trajectories)
    n_test = round(test_fraction * n)
    test = np.random.default_rng([seed, _TEST_STREAM]).permutation(n)[:n_test]
    rest = np.setdiff1d(np.arange(n), test)
    n_val = round(val_fraction * len(rest))
    val = np.random.default_rng([seed, _VAL_STREAM, n]).permutation(rest)[:n_val]
    train = np.setdiff1d(rest, val)
    split = Split(train=np.sort(train), val=np.sort(val), test=np.sort(test))
    for part in need:
        if len(getattr(split, part)) == 0:
            raise ConfigError(
                f"{name}: n_trajectories = {n} with data.test_fraction = {test_fraction} and "
                f"data.val_fraction = {val_fraction} leaves an empty {part} set; allowed: settings that give "
                f"every needed part (train, val for training envs; test for test envs) at least one trajectory"
            )
    return split
