"""Generate (or reuse) one environment's dataset: ``python -m pgnn.generate env=flat_horizontal [regime=friction]``.

What it does is logged to the console; the dataset directory is printed as the last line of stdout.
"""

from __future__ import annotations

import logging
import sys

import hydra
from omegaconf import DictConfig

from pgnn.data import load_dataset
from pgnn.errors import ConfigError, MenagerieUnavailable

log = logging.getLogger(__name__)


def generate(cfg: DictConfig):
    """Load or generate the dataset of ``cfg.env``; returns the ``Dataset``.

    A relative ``paths.data_dir`` is relative to the directory the command started in (Hydra's
    ``runtime.cwd``), also when ``hydra.job.chdir=true`` runs each job in its own directory, so every job
    shares the cache that ``python -m pgnn.train`` reads.
    """
    data_dir = cfg.paths.data_dir
    if data_dir is not None:
        data_dir = hydra.utils.to_absolute_path(str(data_dir))
    return load_dataset(cfg.env, data_dir=data_dir, workers=cfg.workers)


@hydra.main(version_base="1.3", config_path="../conf", config_name="generate")
def main(cfg: DictConfig) -> None:
    try:
        dataset = generate(cfg)
    except (ConfigError, MenagerieUnavailable) as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    meta = dataset.meta
    log.info(
        "%s (regime %s): %d trajectories, %d samples, contact fraction %.3f",
        meta["env"],
        meta["regime"],
        meta["n_trajectories"],
        meta["n_samples"],
        meta["contact_fraction"],
    )
    print(dataset.path)


if __name__ == "__main__":
    main()
