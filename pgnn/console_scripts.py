"""The Hydra apps' console scripts, ``pgnn-train``, ``pgnn-generate`` and ``pgnn-sensitivity`` (pyproject.toml).

Each runs its module exactly as ``python -m pgnn.train`` does: as ``__main__``, with the module's
``__spec__``. That is what makes Hydra find the configs: for the task function of a ``__main__``
module, ``@hydra.main(config_path="../conf")`` is resolved against the module's file
(``<checkout>/conf``); for one imported from an installed module (a plain ``pgnn.train:main`` entry
point) it is resolved inside the Python package (``pkg://conf``, which is no package) and nothing is
found. ``sys.argv[0]`` stays the command's path, so Hydra's completion install script
(``pgnn-train -sc install=bash``) names the command. The argparse commands (report, rollouts, export,
bench) need none of this: their entry points are their modules' ``main``.
"""

from __future__ import annotations

import importlib.util
import pathlib
import sys

# <checkout>/conf: what config_path="../conf" names from pgnn/train.py, generate.py and sensitivity.py
CONF = pathlib.Path(__file__).resolve().parent.parent / "conf"


def run_as_main(module: str) -> None:
    """Run ``module`` as ``python -m <module>`` would, keeping ``sys.argv``; exit 2 with one line without conf/."""
    if not CONF.is_dir():  # a wheel (pip install . without -e) holds pgnn/, not the checkout's conf/
        print(
            f"error: pgnn's Hydra configs are not at {CONF}: install pgnn from its checkout with "
            f"pip install -e ., or run python -m {module} in the checkout",
            file=sys.stderr,
        )
        sys.exit(2)
    spec = importlib.util.find_spec(module)
    main = importlib.util.module_from_spec(spec)
    main.__name__ = "__main__"  # its `if __name__ == "__main__": main()` runs, as under python -m
    previous = sys.modules["__main__"]
    sys.modules["__main__"] = main  # pickle and the ensemble launcher find its task function by this module
    try:
        exec(spec.loader.get_code(module), main.__dict__)  # what runpy does for python -m
    finally:
        sys.modules["__main__"] = previous


def train() -> None:
    """``pgnn-train``: ``python -m pgnn.train``."""
    run_as_main("pgnn.train")


def generate() -> None:
    """``pgnn-generate``: ``python -m pgnn.generate``."""
    run_as_main("pgnn.generate")


def sensitivity() -> None:
    """``pgnn-sensitivity``: ``python -m pgnn.sensitivity``."""
    run_as_main("pgnn.sensitivity")
