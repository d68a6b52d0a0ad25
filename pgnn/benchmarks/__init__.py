"""Measurements behind ``python -m pgnn.bench``: speed and memory figures, never pass/fail tests."""

import pathlib

CONF = pathlib.Path(__file__).resolve().parents[2] / "conf"  # the Hydra configs the benchmarks compose
