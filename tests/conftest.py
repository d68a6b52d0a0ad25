"""Shared test set-up: the offline Menagerie folder and the session's dataset cache (helpers live in helpers/)."""

from __future__ import annotations

import os
import pathlib

import pytest
from helpers.paths import REPO

import pgnn  # noqa: F401  first: MuJoCo without OpenGL in the test process too, whatever MUJOCO_GL says

_SHARED_MENAGERIE = REPO.parent / "shared" / "menagerie"

# Tests run offline: use the Menagerie folder beside the checkout unless one is configured.
if "MENAGERIE_ROOT" not in os.environ and _SHARED_MENAGERIE.is_dir():
    os.environ["MENAGERIE_ROOT"] = str(_SHARED_MENAGERIE)


@pytest.fixture(scope="session")
def data_root(tmp_path_factory) -> pathlib.Path:
    """One dataset cache shared by the tests of a session (datasets are keyed by config hash)."""
    return tmp_path_factory.mktemp("datasets")


@pytest.fixture(scope="session")
def data_dir(data_root) -> pathlib.Path:
    """Dataset cache for training tests (the same session cache)."""
    return data_root
