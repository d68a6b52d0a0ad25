"""Where the checkout and its Hydra configs are."""

from __future__ import annotations

import pathlib

REPO = pathlib.Path(__file__).resolve().parents[2]
CONF = REPO / "conf"
