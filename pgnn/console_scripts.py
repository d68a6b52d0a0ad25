"""The Hydra apps' console scripts, ``pgnn-train`` and ``pgnn-generate`` (``[project.scripts]`` in pyproject.toml).

``python -m pgnn.train`` runs ``pgnn/train.py`` as ``__main__``, and Hydra resolves its
``@hydra.main(config_path="../conf")`` against that file: ``<checkout>/conf``. An installed command
imports ``pgnn.train`` instead, and for a task function of an imported module Hydra resolves a relative
``config_path`` inside the Python package (``pkg://conf``, which is no package), so ``pgnn.train:main``
as an entry point finds no config. These entry points call the same ``main`` with Hydra's own
``--config-path`` set to that same directory (a user's ``--config-path`` still wins: it comes later).
The argparse commands (report, rollouts, export, bench) need none of this: their entry points are
their modules' ``main``.
"""

from __future__ import annotations

import pathlib
import sys
from collections.abc import Callable

# <checkout>/conf: what config_path="../conf" names from pgnn/train.py and pgnn/generate.py
CONF = pathlib.Path(__file__).resolve().parent.parent / "conf"


def _run_hydra_app(main: Callable[[], object]) -> None:
    if not CONF.is_dir():  # a wheel (pip install . without -e) holds pgnn/, not the checkout's conf/
        print(
            f"error: pgnn's Hydra configs are not at {CONF}: install pgnn from its checkout with "
            f"pip install -e ., or run python -m {main.__module__} in the checkout",
            file=sys.stderr,
        )
        sys.exit(2)
    sys.argv[1:1] = [f"--config-path={CONF}"]
    main()


def train() -> None:
    """``pgnn-train``: ``python -m pgnn.train``."""
    from pgnn.train import main

    _run_hydra_app(main)


def generate() -> None:
    """``pgnn-generate``: ``python -m pgnn.generate``."""
    from pgnn.generate import main

    _run_hydra_app(main)
