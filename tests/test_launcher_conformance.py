"""Hydra's own launcher conformance suites run against ``hydra/launcher=ensemble``.

The suites of ``hydra.test_utils.launcher_common_tests``, parametrised as Hydra's joblib plugin
(``plugins/hydra_joblib_launcher/tests/test_joblib_launcher.py``) and Hydra's basic launcher
(``tests/test_basic_launcher.py``, the batched sweeper) run them. Their task functions are not pgnn's
and most of their jobs set ``hydra.job.chdir``, so the ensemble launcher runs them one at a time as
Hydra's basic launcher does; what they check is Hydra's contract (returns, output dirs, ``.hydra``
files, job names, working directories).
"""

from __future__ import annotations

from hydra.core.plugins import Plugins
from hydra.plugins.launcher import Launcher
from hydra.test_utils.launcher_common_tests import (
    BatchedSweeperTestSuite,
    IntegrationTestSuite,
    LauncherTestSuite,
)
from pytest import mark

from hydra_plugins.pgnn_ensemble_launcher.ensemble_launcher import EnsembleLauncher


def test_discovery() -> None:
    # As the joblib plugin's test: Hydra's plugin scan finds the launcher.
    assert EnsembleLauncher.__name__ in [x.__name__ for x in Plugins.instance().discover(Launcher)]


@mark.parametrize("launcher_name, overrides", [("ensemble", [])])
class TestEnsembleLauncher(LauncherTestSuite):
    """Hydra's launcher test suite."""


@mark.parametrize("launcher_name, overrides", [("ensemble", ["hydra/sweeper=basic", "hydra.sweeper.max_batch_size=2"])])
class TestEnsembleLauncherWithBatching(BatchedSweeperTestSuite):
    """Hydra's batched sweeper suite: the basic sweeper hands the launcher batches of at most 2 jobs."""


@mark.parametrize(
    "task_launcher_cfg, extra_flags",
    [({}, ["-m", "hydra/job_logging=hydra_debug", "hydra/job_logging=disabled", "hydra/launcher=ensemble"])],
)
class TestEnsembleLauncherIntegration(IntegrationTestSuite):
    """Hydra's integration suite: small apps run with ``python <task>.py -m``."""
