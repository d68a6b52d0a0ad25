"""Train and test one model on one scenario: ``python -m pgnn.train [scenario=...] [model=...] [-m ...]``.

The thin Hydra entry point of ``pgnn.training.train`` (tests and the launcher call the library). A
run leaves TensorBoard logs, checkpoints, a test figure and ``results.json`` (written last and
atomically, only when the run succeeded) in its directory. Importing ``pgnn.training`` registers the
``pgnn_run_id`` resolver that names run and sweep directories (``conf/hydra``).
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from pgnn.errors import ConfigError, NonFiniteLossError
from pgnn.training import log_lightning_through_hydra, on_job_failed, train


@hydra.main(version_base="1.3", config_path="../conf", config_name="train")
def main(cfg: DictConfig) -> float | None:
    """Train the run of ``cfg``; exit with status 2 and one line on stderr on a config or non-finite-loss error.

    Returns:
        The best validation MSE (the metric a sweeper minimises), or None when another process trains the run.
    """
    log_lightning_through_hydra()
    try:
        results, _ = train(cfg)
    except (ConfigError, NonFiniteLossError) as err:
        on_job_failed(cfg)
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    if results["status"] != "ok":
        return None
    return results["best_val_mse"]


if __name__ == "__main__":
    main()
