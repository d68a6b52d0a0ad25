"""Composed ``train`` and ``generate`` configs, as ``python -m pgnn.train`` / ``pgnn.generate`` would see them."""

from __future__ import annotations

import pathlib

from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from helpers.paths import CONF

# 10 one-second trajectories (100 samples each): 7 train, 2 val, 1 test trajectory
TINY_ENV = ["scenario.envs.flat_horizontal.n_trajectories=10", "scenario.envs.flat_horizontal.period_s=1"]
# For runs whose test is about the launchers, the run directories and the processes, not the step: the uncompiled
# step trains the same way, and a `python -m pgnn.train` process saves its compiling (2-6 s with a warm compile
# cache, 10-26 s on a new machine). The compiled step is tested in-process (test_member_step.py) and through the
# command line (test_train.py, test_bench.py, test_process_lifetime.py: inductor's compile workers are processes too).
UNCOMPILED = "trainer.compile=false"


def compose_generate(*overrides: str) -> DictConfig:
    """The ``generate`` config with ``overrides``."""
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF)):
        return compose(config_name="generate", overrides=list(overrides))


def compose_train(*overrides: str, hydra: bool = False) -> DictConfig:
    """The ``train`` config with ``overrides``; ``hydra``: with its ``hydra`` node, made the current HydraConfig."""
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF)):
        cfg = compose(config_name="train", overrides=list(overrides), return_hydra_config=hydra)
    if hydra:
        HydraConfig().set_config(cfg)
    return cfg


def make_cfg(
    out: pathlib.Path, data_dir: pathlib.Path, *overrides: str, tiny: tuple[str, ...] = tuple(TINY_ENV)
) -> DictConfig:
    """The train config of a tiny 2-epoch run into ``out`` (``tiny``: the overrides that make the data small)."""
    paths = [f"paths.data_dir={data_dir}", f"paths.output_dir={out}", f"output_dir={out}"]
    return compose_train(*paths, "trainer.max_epochs=2", *tiny, *overrides, hydra=True)


def run(out: pathlib.Path, data_dir: pathlib.Path, *overrides: str) -> tuple[dict, dict]:
    """``pgnn.training.train`` on ``make_cfg(out, data_dir, *overrides)``: (results, objects)."""
    from pgnn import training  # here: modules that only compose configs need no training code

    return training.train(make_cfg(out, data_dir, *overrides))


# Two small planes (10 one-second trajectories each): trained on the flat plane (always in contact),
# tested on the 45 degree plane (mostly free motion): tests/test_baselines.py, tests/test_control_metrics.py
TINY_TWO_PLANES = [
    f"scenario.envs.{env}.{k}"
    for env in ("flat_horizontal", "incline_horizontal")
    for k in ("n_trajectories=10", "period_s=1")
]


def flat_to_incline_datamodule(data_dir: pathlib.Path):
    """The set-up data module of ``scenario=flat_to_incline`` on ``TINY_TWO_PLANES``."""
    from pgnn.data.datamodule import ContactDataModule

    cfg = compose_train("scenario=flat_to_incline", f"paths.data_dir={data_dir}", *TINY_TWO_PLANES)
    module = ContactDataModule(
        envs=cfg.scenario.envs, train=list(cfg.scenario.train), test=list(cfg.scenario.test), data_dir=data_dir
    )
    module.setup("fit")
    return module
