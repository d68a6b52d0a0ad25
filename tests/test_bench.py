"""``python -m pgnn.bench --quick`` runs end to end and reports every figure (no speed is asserted)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from conftest import REPO


def test_quick_benchmark_writes_every_figure(tmp_path):
    out = tmp_path / "bench.json"
    done = subprocess.run(
        [sys.executable, "-m", "pgnn.bench", "--quick", "--data-dir", str(tmp_path / "data"), "--out", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(REPO)},
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.strip().splitlines()[-1] == str(out)
    result = json.loads(out.read_text())
    for model in ("pgnn", "ffnn"):
        row = result["training"][model]
        assert row["pgnn_samples_per_s"] > 0 and row["bare_samples_per_s"] > 0
        assert row["ratio"] == row["pgnn_samples_per_s"] / row["bare_samples_per_s"]
    assert result["peak_memory_mb"] > 50
    generation = result["generation"]
    assert generation["mj_step_per_s"] > 0
    for workers in (1, 2):
        assert generation[f"workers_{workers}"]["seconds"] > 0
    assert "pgnn" in done.stdout and "mj_step" in done.stdout


def test_bad_benchmark_argument_is_rejected(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "pgnn.bench", "--epochs", "0"], cwd=REPO, capture_output=True, text=True
    )
    assert done.returncode == 2 and "--epochs" in done.stderr and "Traceback" not in done.stderr
