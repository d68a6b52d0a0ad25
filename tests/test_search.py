"""λ search with Optuna (``+search=lambda``) chooses on the validation MSE, never the test set."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import yaml
from helpers.configs import TINY_ENV
from helpers.paths import REPO
from helpers.processes import HANG_GUARD_S


@pytest.mark.slow  # a real Optuna search (a multirun)
def test_two_optuna_trials_pick_the_lowest_validation_mse(tmp_path, data_dir):
    args = ["-m", "+search=lambda", "hydra.sweeper.n_trials=2", "trainer.max_epochs=1"]
    args += [f"paths.output_dir={tmp_path}", f"paths.data_dir={data_dir}", *TINY_ENV]
    done = subprocess.run(
        [sys.executable, "-m", "pgnn.train", *args], cwd=REPO, capture_output=True, text=True, timeout=HANG_GUARD_S
    )
    assert done.returncode == 0, done.stderr[-3000:]
    (sweep,) = tmp_path.glob("multirun/lambda_search/*")
    trials = [json.loads(p.read_text()) for p in sorted(sweep.glob("trial*/results.json"))]
    assert len(trials) == 2 and {t["model"] for t in trials} == {"pgnn"}
    best = yaml.safe_load((sweep / "optimization_results.yaml").read_text())
    chosen = min(trials, key=lambda t: t["best_val_mse"])
    assert best["best_value"] == chosen["best_val_mse"]  # the validation MSE, as the runs wrote it
    assert best["best_params"]["lambda_imp"] == chosen["lambda_schedule"].get(
        "value", chosen["lambda_schedule"].get("floor")
    )
    assert 0.1 <= best["best_params"]["lambda_imp"] <= 1000
