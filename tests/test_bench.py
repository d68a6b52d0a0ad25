"""``python -m pgnn.bench --quick`` runs end to end and reports every figure (no speed is asserted)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from helpers.paths import REPO
from helpers.processes import python_m


@pytest.mark.slow  # the quick benchmark: compiles, trains, generates and sweeps (~5 min on 2 idle cores)
def test_quick_benchmark_writes_every_figure(tmp_path):
    out = tmp_path / "bench.json"
    # MUJOCO_GL=osmesa as a headless user exports it: with OSMesa loaded, triton's import used to segfault
    done = python_m(
        "pgnn.bench", "--quick", "--data-dir", str(tmp_path / "data"), "--out", str(out), MUJOCO_GL="osmesa"
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.strip().splitlines()[-1] == str(out)
    result = json.loads(out.read_text())
    for model in ("pgnn", "ffnn"):
        row = result["training"][model]
        for key in ("compiled", "eager", "bare"):
            assert row[f"{key}_samples_per_s"] > 0, key
        assert row["compiled_vs_bare"] > 0 and row["eager_vs_bare"] > 0 and row["compiled_vs_eager"] > 0
        if row["training_step"] == "compiled":
            assert row["compile_s"] > 0
        else:  # no C++ compiler here: the row says why the "compiled" run was eager
            assert row["training_step"] == "eager" and row["fallback_reason"]
    assert result["peak_memory_mb"] > 50
    generation = result["generation"]
    assert generation["mj_step_per_s"] > 0
    for workers in (1, 2):
        assert generation[f"workers_{workers}"]["seconds"] > 0
    sweep = result["sweep"]
    assert sweep["jobs"] == 2 and sweep["experiments"]["table2"]["runs"] == sweep["runs"] == 2  # ffnn, pgnn
    assert sweep["sequential_s"] > 0 and sweep["parallel_s"] > 0 and sweep["speedup"] > 0
    ensemble = result["ensemble"]
    assert result["sizes"]["members"] == [3] and set(ensemble["runs"]) == {"1", "3"}
    assert ensemble["bare_eager_samples_per_s"] > 0 and ensemble["single_eager_samples_per_s"] > 0
    for row in ensemble["runs"].values():
        assert row["member_samples_per_s"] > 0 and row["ratio_vs_bare"] > 0
        assert row["training_step"] == "compiled" or row["fallback_reason"]
    rolled = result["rollouts"]
    assert rolled["runs"] == 2 and rolled["trajectories"] == 1
    assert rolled["single_runs_per_s"] > 0 and rolled["lockstep_runs_per_s"] > 0 and rolled["speedup"] > 0
    assert rolled["max_relative_difference"] < 1e-4  # lockstep scores each run as alone (float32 rounding)
    assert "pgnn" in done.stdout and "mj_step" in done.stdout and "speed-up" in done.stdout
    assert "in lockstep" in done.stdout
    assert "K = 3 members" in done.stdout


def test_bad_benchmark_argument_is_rejected(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "pgnn.bench", "--epochs", "0"], cwd=REPO, capture_output=True, text=True
    )
    assert done.returncode == 2 and "--epochs" in done.stderr and "Traceback" not in done.stderr


def test_sweep_benchmark_times_the_scenarios_the_sweep_runs():
    from pgnn.benchmarks.sweep import sweep_scenarios

    assert sweep_scenarios("table1", []) == ["flat", "incline", "all"]
    assert sweep_scenarios("table2", ["seed=0"]) == ["flat_to_incline", "incline_to_flat"]
    assert sweep_scenarios("table2", ["scenario=flat_to_incline"]) == ["flat_to_incline"]


def test_sweep_benchmark_fails_loudly_when_a_job_fails(tmp_path):
    from pgnn.benchmarks.sweep import run_sweep

    with pytest.raises(RuntimeError, match=r"data\.batch_size"):
        run_sweep("table2", ["seed=0", "model=ffnn", "data.batch_size=0"], sweep_dir=tmp_path / "sweep", jobs=1)
