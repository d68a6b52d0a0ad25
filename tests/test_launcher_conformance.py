"""Hydra's own launcher conformance suites run against ``hydra/launcher=ensemble``.

The suites of ``hydra.test_utils.launcher_common_tests``, parametrised as Hydra's joblib plugin
(``plugins/hydra_joblib_launcher/tests/test_joblib_launcher.py``) and Hydra's basic launcher
(``tests/test_basic_launcher.py``, the batched sweeper) run them. Their task functions are not pgnn's
and most of their jobs set ``hydra.job.chdir``, so the ensemble launcher runs them one at a time as
Hydra's basic launcher does; what they check is Hydra's contract (returns, output dirs, ``.hydra``
files, job names, working directories).
"""

from __future__ import annotations

import copy

from hydra import version
from hydra.core.plugins import Plugins
from hydra.core.singleton import Singleton
from hydra.plugins.launcher import Launcher
from hydra.test_utils.launcher_common_tests import (
    BatchedSweeperTestSuite,
    IntegrationTestSuite,
    LauncherTestSuite,
)
from pytest import fixture, mark

from hydra_plugins.pgnn_ensemble_launcher.ensemble_launcher import EnsembleLauncher


@fixture(autouse=True)
def version_base_of_a_fresh_process():
    """The suites' apps set no ``version_base``, so they expect Hydra's default for a process where none was
    set (1.1: ``hydra.job.chdir`` true). It is process-wide: every ``hydra.compose``/``initialize`` of the
    other tests in this session set it to 1.3 (a job then stays in the working directory and the suites'
    checks of its log file fail). Set as a fresh process has it, and restored after, as Hydra's own
    ``hydra_restore_singletons`` restores singletons."""
    state = copy.deepcopy(Singleton.get_state())
    version.setbase("1.1")
    yield
    Singleton.set_state(state)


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
