"""The config hash names a result: it follows what determines the result, not where a run writes or a class lives."""

from __future__ import annotations

import pytest
from hydra import compose, initialize
from hydra.core.hydra_config import HydraConfig
from omegaconf import OmegaConf

from pgnn.training import run_config_hash

SCHEDULES = {"constant": "Constant", "warm": "Warm", "cold": "Cold", "annealing": "Annealing", "relobralo": "ReLoBRaLo"}


def _cfg(*overrides: str):
    with initialize(version_base="1.3", config_path="../conf"):
        cfg = compose("train", overrides=list(overrides), return_hydra_config=True)
    HydraConfig().set_config(cfg)  # output_dir is ${hydra:runtime.output_dir}
    return cfg


@pytest.mark.parametrize("schedule", sorted(SCHEDULES))
def test_a_schedule_hashes_as_it_did_before_its_class_moved(schedule):
    """Sweeps trained when the schedules lived in pgnn.callbacks.lambda_schedule stay finished and resumable."""
    cfg = _cfg(f"lambda_schedule={schedule}")
    assert cfg.lambda_schedule._target_ == f"pgnn.modules.lambda_rules.{SCHEDULES[schedule]}"
    before = OmegaConf.create(OmegaConf.to_container(cfg))
    before.lambda_schedule._target_ = f"pgnn.callbacks.lambda_schedule.{SCHEDULES[schedule]}"
    assert run_config_hash(cfg) == run_config_hash(before)
    unknown = OmegaConf.create(OmegaConf.to_container(cfg))
    unknown.lambda_schedule._target_ = f"elsewhere.{SCHEDULES[schedule]}"
    assert run_config_hash(unknown) != run_config_hash(cfg)


def test_the_hash_follows_what_determines_the_result_only():
    base = run_config_hash(_cfg())
    for changed in ("seed=1", "lambda_imp=10", "model=ffnn", "data.batch_size=32", "regime=friction"):
        assert run_config_hash(_cfg(changed)) != base, changed
    for where in ("workers=2", "paths.data_dir=/elsewhere", "paths.output_dir=/elsewhere"):
        assert run_config_hash(_cfg(where)) == base, where
