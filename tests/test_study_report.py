"""The study's report sections: runs scored as several cells, the conditions map, data efficiency.

A hand-made sweep (results.json files written here with chosen values), so every number can be checked
against one computed here with numpy or by hand.
"""

from __future__ import annotations

import csv
import json
import pathlib
import shutil

import numpy as np
import pytest

from pgnn.report import report
from pgnn.reporting.collect import collect
from pgnn.reporting.section_key import SectionKey
from pgnn.reporting.sections.tip_height import tip_height_examples
from pgnn.reporting.statistics import holm_adjust
from pgnn.results import RESULTS_FORMAT_VERSION, ROLLOUTS_FILE, ROLLOUTS_FORMAT_VERSION

SEEDS = range(6)
# per-seed nMSE on each test env of a flat_and_transfer run: (regime, env, model) -> values
# friction: PGNN half of FFNN on every seed on the flat plane (ratio exactly 2, Wilcoxon p = 2/64);
# smooth: no consistent direction.
NMSE = {
    ("friction", "flat_horizontal", "ffnn"): [0.40, 0.50, 0.60, 0.44, 0.52, 0.48],
    ("friction", "flat_horizontal", "pgnn"): [0.20, 0.25, 0.30, 0.22, 0.26, 0.24],
    ("friction", "incline_horizontal", "ffnn"): [3.0, 3.1, 2.9, 3.3, 3.2, 3.0],
    ("friction", "incline_horizontal", "pgnn"): [3.1, 3.0, 3.0, 3.2, 3.3, 2.9],
    ("smooth", "flat_horizontal", "ffnn"): [0.30, 0.20, 0.31, 0.25, 0.22, 0.27],
    ("smooth", "flat_horizontal", "pgnn"): [0.28, 0.24, 0.29, 0.26, 0.21, 0.30],
    ("smooth", "incline_horizontal", "ffnn"): [2.0, 2.2, 2.1, 1.9, 2.3, 2.0],
    ("smooth", "incline_horizontal", "pgnn"): [2.1, 2.0, 2.2, 2.0, 2.1, 2.2],
}
CELLS = {"flat": "flat_horizontal", "flat_to_incline": "incline_horizontal"}
CELLS_CONFIG = {scenario: [env] for scenario, env in CELLS.items()}  # as conf/scenario/flat_and_transfer.yaml
TRUE_VIOLATION = {"flat_horizontal": 0.05, "incline_horizontal": 0.7}  # the labels' violation rate per test env
# data efficiency on the smooth flat plane: (N, model) -> nMSE per seed
EFFICIENCY = {
    (2, "ffnn"): [0.9, 1.1, 1.0, 0.95, 1.05, 1.0],
    (2, "pgnn"): [0.8, 0.9, 0.85, 0.7, 0.95, 0.9],
    (5, "ffnn"): [0.6, 0.7, 0.65, 0.62, 0.68, 0.66],
    (5, "pgnn"): [0.61, 0.69, 0.66, 0.6, 0.7, 0.64],
}

FOLD1_NMSE = {("ffnn", 0): 0.5, ("ffnn", 1): 0.3, ("pgnn", 0): 0.25, ("pgnn", 1): 0.3}


def _scores(nmse: float, violation: float, violation_true: float | None = None) -> dict:
    scores = {"nmse": nmse, "mse": 2 * nmse, "mse_phys": 3 * nmse, "violation_rate": violation}
    if violation_true is not None:  # the test labels' own rate: a property of the env, the same for every model
        scores["violation_rate_true"] = violation_true
    return scores


def _write(root: pathlib.Path, name: str, results: dict) -> pathlib.Path:
    job = root / name
    (job / ".hydra").mkdir(parents=True)
    (job / ".hydra" / "config.yaml").write_text(json.dumps({"scenario": {"name": results["scenario"]}}))
    (job / "results.json").write_text(json.dumps(results))
    return job


def _results(regime: str, scenario: str, model: str, seed: int, test: dict, **extra) -> dict:
    return {
        "status": "ok",
        "format_version": RESULTS_FORMAT_VERSION,
        "config_hash": f"{regime}-{scenario}-{model}-{seed}",
        "scenario": scenario,
        "regime": regime,
        "model": model,
        "protocol": "paper",
        "penalty": {"used": model == "pgnn", "kind": "hinge", "second_order": False},
        "lambda_schedule": {"name": "constant", "value": 50.0},
        "seed": seed,
        "split_seed": 0,
        "batch_size": 16,
        "train_envs": ["flat_horizontal"],
        "dataset_hashes": {"flat_horizontal": f"{regime}-flat", "incline_horizontal": f"{regime}-incline"},
        "n_trajectories": {"train": 43, "val": 11, "test": 66},
        "test": test,
        **extra,
    }


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> pathlib.Path:
    root = tmp_path_factory.mktemp("study")
    for regime in ("friction", "smooth"):
        for model in ("ffnn", "pgnn"):
            for seed in SEEDS:
                violation = 0.3 if model == "ffnn" else 0.01
                per_env = {
                    env: _scores(NMSE[(regime, env, model)][seed], violation, TRUE_VIOLATION[env])
                    for env in CELLS.values()
                }
                test = {**_scores(99.0, 0.5), "per_env": per_env}  # the pooled block is not any cell's
                results = _results(
                    regime, "flat_and_transfer", model, seed, test, cells=CELLS_CONFIG,
                    test_envs=["flat_horizontal", "incline_horizontal"],
                )  # fmt: skip
                _write(root, f"{regime}/{model}/seed{seed}", results)
    for (model, seed), value in FOLD1_NMSE.items():  # fold 1 of the smooth flat plane, seeds 0 and 1
        per_env = {env: _scores(value, 0.1) for env in CELLS.values()}
        results = _results(
            "smooth", "flat_and_transfer", model, seed, {**_scores(99.0, 0.5), "per_env": per_env}, cells=CELLS
        )
        results["split_seed"] = 1
        _write(root, f"fold1/{model}/seed{seed}", results)
    constant = _results("smooth", "flat", "constant", 0, _scores(1.05, 1.0), train_trajectories=2, baseline="constant")
    constant["penalty"]["used"] = False
    constant["dataset_hashes"] = {"flat_horizontal": "smooth-flat"}
    _write(root, "efficiency/n2/constant", constant)  # the reference, one seed, at N = 2 only
    for (n, model), values in EFFICIENCY.items():
        for seed, value in enumerate(values):
            counts = {"train": n - max(round(0.2 * n), 1), "val": max(round(0.2 * n), 1), "test": 6}
            results = _results(
                "smooth", "flat", model, seed, _scores(value, 0.2), train_trajectories=n, n_trajectories=counts
            )
            results["dataset_hashes"] = {"flat_horizontal": "smooth-flat"}
            _write(root, f"efficiency/n{n}/{model}/seed{seed}", results)
    return root


def _row(text: str, section: str, start: str) -> list[str]:
    body = text.split(f"## {section}", 1)[1].split("\n## ", 1)[0]
    line = next(line for line in body.splitlines() if line.startswith(start))
    return [cell.strip() for cell in line.strip().strip("|").split("|")]


def test_a_run_with_cells_is_scored_as_each_cell_on_that_env_alone(study):
    sweep = collect([study])
    views = [
        r for r in sweep.runs if r.results.get("trained_as") == "flat_and_transfer" and r.results["split_seed"] == 0
    ]
    assert len(views) == 2 * 2 * 6 * 2  # regimes x models x seeds x cells
    one = next(r for r in views if r.regime == "friction" and r.model == "pgnn" and r.seed == 3)
    same_run = [r for r in views if r.path == one.path]
    assert sorted(r.scenario for r in same_run) == ["flat", "flat_to_incline"]
    assert sweep.finished_jobs == 2 * 2 * 6 + 4 + 1 + 4 * 6  # one job per run, not per cell
    for view in same_run:
        env = CELLS[view.scenario]
        assert view.results["test"]["nmse"] == NMSE[("friction", env, "pgnn")][3]  # the env's own, not 99
        assert view.results["test_envs"] == [env]
    flat = next(r for r in same_run if r.scenario == "flat")
    assert flat.results["dataset_hashes"] == {"flat_horizontal": "friction-flat"}  # as a flat run records


def test_a_cell_naming_an_env_the_run_was_not_tested_on_is_skipped(tmp_path):
    test = {**_scores(0.5, 0.1), "per_env": {"flat_horizontal": _scores(0.5, 0.1)}}
    _write(tmp_path, "bad", _results("smooth", "flat_and_transfer", "ffnn", 0, test, cells=CELLS_CONFIG))
    _write(tmp_path, "good", _results("smooth", "flat", "ffnn", 0, _scores(0.4, 0.1)))
    sweep = collect([tmp_path])
    assert [r.scenario for r in sweep.runs] == ["flat"]
    assert "flat_to_incline" in sweep.skipped[0].reason and "incline_horizontal" in sweep.skipped[0].reason


def test_the_conditions_map_is_the_paired_ratio_per_regime_and_scenario(study, tmp_path):
    out = tmp_path / "report"
    text = report([study], out).read_text()
    assert (out / "conditions_map.png").stat().st_size > 0
    section = text.split("## Conditions map", 1)[1].split("\n## ", 1)[0]
    assert "Holm's adjustment for the map's 4 comparisons" in section
    # only friction's flat cell is resolved (ratio 2 on every seed); 4 comparisons x 0.05 = 0.2 by chance
    assert "1 of the 4 comparisons are resolved, where about 0.2 would be by chance alone." in section
    # 6 seeds: the smallest exact p is 2/2^6 = 0.03125, and Holm's 4 x 0.03125 = 0.125 >= 0.05
    assert "With 6 seeds the exact test's smallest p is 0.0312" in section and "‡ is out of reach" in section
    header = _row(text, "Conditions map", "| regime |")
    assert header[1:] == ["Flat plane", "Flat → 45°"]
    friction = _row(text, "Conditions map", "| `friction` |")
    # FFNN / PGNN = 2 on every seed: geometric mean 2, resolved (p = 2/64 < 0.05) for PGNN; Holm multiplies
    # the smallest of 4 p-values by 4: 0.125, so it does not survive (no ‡)
    assert friction[1] == "**2 [2, 2] (6) PGNN**"
    smooth = _row(text, "Conditions map", "| `smooth` |")
    ratios = np.array(NMSE[("smooth", "flat_horizontal", "ffnn")]) / NMSE[("smooth", "flat_horizontal", "pgnn")]
    shown = float(smooth[1].split(" ")[0])
    assert shown == pytest.approx(np.exp(np.log(ratios).mean()), rel=2e-3) and "**" not in smooth[1]
    ratios = (
        np.array(NMSE[("friction", "incline_horizontal", "ffnn")]) / NMSE[("friction", "incline_horizontal", "pgnn")]
    )
    assert float(friction[2].split(" ")[0]) == pytest.approx(np.exp(np.log(ratios).mean()), rel=2e-3)
    violation = section.split("Violation rate", 1)[1]
    # each column beside the truth's rate on that column's own test env (the pooled block has none)
    friction = _row("## x\n" + violation, "x", "| `friction` |")
    assert friction[1:] == ["0.3 → 0.01 (truth 0.05)", "0.3 → 0.01 (truth 0.7)"]
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert {r["trained_as"] for r in rows if r["scenario"] == "flat_to_incline"} == {"flat_and_transfer"}


def test_the_data_efficiency_table_has_every_size_and_the_full_data_point(study, tmp_path):
    text = report([study], tmp_path / "report").read_text()
    assert (tmp_path / "report" / "data_efficiency_smooth.png").stat().st_size > 0
    header = _row(text, "Data efficiency (regime `smooth`)", "| N |")
    assert header[2:5] == ["constant (baseline) nMSE", "FFNN nMSE", "PGNN nMSE"]
    assert _row(text, "Data efficiency (regime `smooth`)", "| 2 |")[2] == "1.05"
    assert _row(text, "Data efficiency (regime `smooth`)", "| 5 |")[2] == "—"
    for n in (2, 5):
        cells = _row(text, "Data efficiency (regime `smooth`)", f"| {n} |")
        assert cells[1] == "6"
        for column, model in ((3, "ffnn"), (4, "pgnn")):
            assert float(cells[column].split(" ")[0]) == pytest.approx(np.mean(EFFICIENCY[(n, model)]), rel=5e-4)
    full = _row(text, "Data efficiency (regime `smooth`)", "| 54 |")  # 43 + 11: the conditions run
    assert float(full[3].split(" ")[0]) == pytest.approx(np.mean(NMSE[("smooth", "flat_horizontal", "ffnn")]), rel=5e-4)
    assert "flat (2 trajectories)" not in text.split("## Data efficiency", 1)[0]  # not among Tables 1/2's rows
    # N = 2: PGNN lower on all 6 seeds (exact Wilcoxon p = 2/2^6 = 0.031); N = 5: signs mixed, not resolved
    assert (
        "Of the 2 FFNN / PGNN comparisons below the full data, PGNN is lower in 1 and FFNN in 0, where about 0.1 "
        "would be resolved by chance alone." in text
    )


def test_holm_adjustment_worked_by_hand():
    # sorted 0.01, 0.03, 0.04 of m = 3: 3 x 0.01 = 0.03; 2 x 0.03 = 0.06; 1 x 0.04 = 0.04 -> max(0.06, 0.04)
    assert holm_adjust([0.01, 0.04, 0.03, None]) == pytest.approx([0.03, 0.06, 0.06, None])
    assert holm_adjust([0.5, 0.9]) == [1.0, 1.0]  # capped at 1
    assert holm_adjust([]) == []


def test_the_folds_table_compares_folds_on_the_seeds_every_fold_ran(study, tmp_path):
    text = report([study], tmp_path / "report").read_text()
    section = text.split("## Folds (regime `smooth`)", 1)[1].split("\n## ", 1)[0]
    assert "Flat plane (seeds 0, 1):" in section and "Flat → 45° (seeds 0, 1):" in section
    ffnn = _row(text, "Folds (regime `smooth`)", "| FFNN |")
    fold0 = np.mean(NMSE[("smooth", "flat_horizontal", "ffnn")][:2])  # seeds 0 and 1 only
    assert float(ffnn[1]) == pytest.approx(fold0, rel=5e-4) and float(ffnn[2]) == pytest.approx(0.4)
    assert float(ffnn[3]) == pytest.approx(max(fold0, 0.4) / min(fold0, 0.4), rel=2e-3)
    ratio = _row(text, "Folds (regime `smooth`)", "| FFNN / PGNN |")
    assert float(ratio[2]) == pytest.approx(np.sqrt((0.5 / 0.25) * (0.3 / 0.3)), rel=5e-3)  # geometric mean
    conditions = _row(text, "Conditions map", "| `smooth` |")
    assert "(6)" in conditions[1]  # fold 1's runs are not averaged into fold 0's cells


def _trace_rollouts(results: dict, offset_m: float) -> dict:
    t = [0.0, 0.01, 0.02]
    trajectory = {
        "index": 7,
        "time_to_divergence_s": None,
        "trace": {"t_s": t, "reference_height_m": [0.0, -0.001, 0.0], "model_height_m": [offset_m] * 3},
    }
    mean = {"tracking_rms_mm": 1.0}
    return {
        "format_version": ROLLOUTS_FORMAT_VERSION,
        "checkpoint": "",
        "config_hash": results["config_hash"],
        "n_trajectories": 1,
        "mean": mean,
        "per_env": {"flat_horizontal": {"trajectories": [trajectory], "mean": mean}},
    }


def test_the_tip_height_example_is_one_trajectory_of_the_lowest_seed_both_models_rolled_out(study, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(study, copy)
    for model, seed in (("ffnn", 0), ("ffnn", 1), ("pgnn", 1), ("pgnn", 2)):  # seed 1: the lowest both have
        job = copy / "smooth" / model / f"seed{seed}"
        results = json.loads((job / "results.json").read_text())
        offset = 0.002 if model == "ffnn" else 0.001
        (job / ROLLOUTS_FILE).write_text(json.dumps(_trace_rollouts(results, offset + seed * 1e-4)))
    examples = tip_height_examples(collect([copy]).runs)
    assert list(examples) == [SectionKey("smooth")]  # friction has no rollouts
    example = examples[SectionKey("smooth")]
    assert (example["scenario"], example["seed"], example["index"]) == ("flat", 1, 7)  # no 45° rollouts: flat
    assert example["traces"]["ffnn"]["model_height_m"] == [0.0021] * 3
    assert example["traces"]["pgnn"]["model_height_m"] == [0.0011] * 3
    text = report([copy], tmp_path / "report").read_text()
    assert "![tip height](rollout_tip_height.png)" in text
    assert (tmp_path / "report" / "rollout_tip_height.png").stat().st_size > 0


def test_a_baseline_stands_in_the_tables_of_every_protocol(tmp_path):
    for protocol in ("paper", "budget"):
        for model in ("ffnn", "pgnn"):
            results = _results("smooth", "flat", model, 0, _scores(0.2 if model == "ffnn" else 0.3, 0.1))
            results["protocol"] = protocol
            _write(tmp_path, f"{protocol}/{model}", results)
    constant = _results("smooth", "flat", "constant", 0, _scores(1.0, 0.0), baseline="constant")
    _write(tmp_path, "constant", constant)
    sweep = collect([tmp_path])
    assert sweep.finished_jobs == 5  # the baseline is one job, shown twice
    text = report([tmp_path], tmp_path / "report").read_text()
    for section in ("Table 1 — learning discontinuous dynamics (regime `smooth`)", "Table 1 — learning "
                    "discontinuous dynamics (regime `smooth, protocol budget`)"):  # fmt: skip
        assert _row(text, section, "| Flat plane | constant (baseline) |")[2] == "1"


def test_models_beyond_the_penalty_are_paired_with_ffnn_and_the_papers_pgnn(tmp_path):
    nmse = {"ffnn": [0.2, 0.3, 0.25, 0.22, 0.28, 0.26], "pgnn": [0.21, 0.29, 0.26, 0.2, 0.3, 0.25]}
    nmse["projected"] = [4 * v for v in nmse["ffnn"]]  # 4 times FFNN's on every seed
    for model, values in nmse.items():
        for seed, value in enumerate(values):
            results = _results("smooth", "flat", model, seed, _scores(value, 0.1))
            if model == "projected":
                results["penalty"]["used"] = False
            _write(tmp_path, f"{model}/seed{seed}", results)
    text = report([tmp_path], tmp_path / "report").read_text()
    row = _row(text, "Models beyond the penalty", "| Flat plane | projected |")
    assert row[3] == "6" and row[7] == "0.25 [0.25, 0.25]" and row[8] == "FFNN lower"  # FFNN / projected = 1/4
    assert row[5] == "—"  # no constant predictor was run here
    ratio = np.exp(np.mean(np.log(np.array(nmse["pgnn"]) / nmse["projected"])))
    assert float(row[9].split(" ")[0]) == pytest.approx(ratio, rel=2e-3) and row[10] == "PGNN lower"
    assert "| Flat plane | PGNN |" not in text.split("## Models beyond the penalty", 1)[1]  # the paper's PGNN: Table 1


def test_a_sweep_directory_launched_into_twice_expects_every_job_started_there(tmp_path):
    for seed in range(3):  # the first launch: seeds 0-2; the second rewrote multirun.yaml with seed 3 alone
        _write(tmp_path, f"seed{seed}", _results("smooth", "flat", "ffnn", seed, _scores(0.2, 0.1)))
    (tmp_path / "seed3" / ".hydra").mkdir(parents=True)  # started, no result yet
    (tmp_path / "seed3" / ".hydra" / "config.yaml").write_text(json.dumps({"scenario": {"name": "flat"}}))
    (tmp_path / "multirun.yaml").write_text(json.dumps({"hydra": {"overrides": {"task": ["seed=3"]}}}))
    sweep = collect([tmp_path])
    assert (sweep.finished_jobs, sweep.expected_jobs, len(sweep.unfinished)) == (3, 4, 1)


def test_a_run_recorded_before_the_holdout_setting_repeats_the_same_run_recorded_after(tmp_path):
    new = _results("smooth", "flat", "pgnn", 0, _scores(0.2, 0.1), holdout="random")
    old = {k: v for k, v in _results("smooth", "flat", "pgnn", 0, _scores(0.3, 0.1)).items() if k != "holdout"}
    _write(tmp_path, "a_new", new)
    _write(tmp_path, "b_old", old)  # an earlier session's results.json: no "holdout" key
    sweep = collect([tmp_path])
    assert [r.path.name for r in sweep.runs] == ["a_new"] and len(sweep.repeats) == 1
