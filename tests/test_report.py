"""``python -m pgnn.report``: tables beside the paper with CIs and paired tests, CSV, figures, completeness.

Most tests report on a hand-made sweep (results.json files written here with chosen values), so every
cell can be checked against numbers computed here with numpy; one test reports on a real tiny sweep
of ``python -m pgnn.train`` to check that the report reads what training writes.
"""

from __future__ import annotations

import csv
import itertools
import json
import os
import pathlib
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest
from conftest import REPO
from test_statistics import brute_force_wilcoxon

from pgnn.report import main, report
from pgnn.reporting.collect import RESULTS_FORMAT_VERSION
from pgnn.reporting.tables import Stat

SEEDS = range(6)
# Average test MSE per seed. PGNN is lower than FFNN on every flat seed (resolved: 6 seeds, p = 2/64),
# and either way on the incline (not resolved).
MSE = {
    ("flat", "ffnn"): [0.0021, 0.0017, 0.0030, 0.0019, 0.0025, 0.0023],
    ("flat", "pgnn"): [0.0011, 0.0010, 0.0014, 0.0011, 0.0017, 0.0013],
    ("incline", "ffnn"): [0.0042, 0.0051, 0.0038, 0.0047, 0.0044, 0.0040],
    ("incline", "pgnn"): [0.0035, 0.0062, 0.0036, 0.0052, 0.0039, 0.0046],
}
VIOLATION_RATE_TRUE = 0.25  # a property of the test data: the same for every run
PAPER_SCHEDULE = {"name": "constant", "value": 50}


def _test_metrics(scenario: str, model: str, seed: int) -> dict:
    mse = MSE[(scenario, model)][seed]
    return {
        "mse": mse,
        "mse_contact": 1.2 * mse + 1e-4 * seed,
        "mse_free": 0.7 * mse,
        "violation_rate": (0.1 + 0.02 * seed) if model == "ffnn" else 0.001 * seed,
        "violation_rate_true": VIOLATION_RATE_TRUE,
        "violation_mean": 1e-3,
    }


def _write_job(root: pathlib.Path, scenario: str, model: str, seed: int, test: dict, schedule=PAPER_SCHEDULE):
    """A job directory as ``python -m pgnn.train -m`` leaves it: .hydra/config.yaml and results.json."""
    job = root / scenario / model / f"{schedule['name']}_{schedule['value']}" / f"seed{seed}"
    (job / ".hydra").mkdir(parents=True)
    config = {"scenario": {"name": scenario}, "model": {"name": model}, "seed": seed, "regime": {"regime": "smooth"}}
    (job / ".hydra" / "config.yaml").write_text(json.dumps(config))  # JSON is YAML
    results = {
        "status": "ok",
        "format_version": RESULTS_FORMAT_VERSION,
        "scenario": scenario,
        "regime": "smooth",
        "model": model,
        "penalty": {"used": model == "pgnn", "kind": "hinge", "second_order": False},
        "lambda_schedule": schedule,
        "seed": seed,
        "split_seed": 0,
        "batch_size": 256,
        "dataset_hashes": {"flat_horizontal": "0123456789ab"},
        "epochs_run": 10,
        "best_epoch": 9,
        "wall_time_s": 1.0,
        "throughput_samples_per_s": 1e4,
        "test": test,
    }
    (job / "results.json").write_text(json.dumps(results))
    return job


def _write_multirun(root: pathlib.Path, *task: str) -> None:
    (root / "multirun.yaml").write_text(json.dumps({"hydra": {"overrides": {"task": list(task)}}}))


@pytest.fixture(scope="module")
def sweep(tmp_path_factory) -> pathlib.Path:
    """Table 1's flat and 45° rows: FFNN and PGNN (constant λ = 50), 6 seeds each."""
    root = tmp_path_factory.mktemp("sweep") / "table1"
    for (scenario, model), seed in itertools.product(MSE, SEEDS):
        _write_job(root, scenario, model, seed, _test_metrics(scenario, model, seed))
    _write_multirun(root, "scenario=flat,incline", "model=ffnn,pgnn", "seed=0,1,2,3,4,5")
    return root


@pytest.fixture(scope="module")
def ablation(tmp_path_factory) -> pathlib.Path:
    """The λ ablation on the flat plane: PGNN with constant and cold-start λ = 1 and 50, seed 0."""
    root = tmp_path_factory.mktemp("ablation") / "lambda"
    for name, value in itertools.product(("constant", "cold"), (1, 50)):
        schedule = {"name": name, "value": value, **({"off_epochs": 10, "ramp_epochs": 10} if name == "cold" else {})}
        test = _test_metrics("flat", "pgnn", 0)
        if schedule != PAPER_SCHEDULE:  # constant λ = 50, seed 0 is the same job as Table 1's
            test = {**test, "mse": test["mse"] * (1.5 if value == 1 else 1.1)}
        _write_job(root, "flat", "pgnn", 0, test, schedule)
    _write_multirun(root, "model=pgnn", "lambda_schedule=constant,cold", "lambda_imp=1,50", "seed=0")
    return root


def _cells(text: str, start: str, section: str | None = None) -> list[str]:
    """The cells of the first table row starting with ``start`` (in ``## section`` when given)."""
    if section is not None:
        text = text.split(f"## {section}", 1)[1].split("\n## ", 1)[0]
    line = next(line for line in text.splitlines() if line.startswith(start))
    return [cell.strip() for cell in line.strip().strip("|").split("|")]


def _ratio_cells(text: str, label: str, section: str = "Table 1") -> list[str]:
    """Environment, ours, seeds, Wilcoxon p, verdict, paper: the paired-ratio row of ``label``."""
    after = text.split(f"## {section}", 1)[1].split("Paired ratio", 1)[1]
    return _cells(after, f"| {label} |")


def _estimate(cell: str) -> tuple[float, float, float]:
    """``mean [low, high]`` -> the three numbers."""
    match = re.fullmatch(r"(\S+) \[(\S+), (\S+)\]", cell)
    assert match, cell
    return tuple(float(g) for g in match.groups())


def _exact_bootstrap_ci(values) -> tuple[float, float]:
    """The ideal percentile bootstrap CI of the mean: quantiles over all n^n equally likely resamples."""
    values = np.asarray(values, dtype=float)
    resamples = np.array(list(itertools.product(range(values.size), repeat=values.size)))
    return tuple(np.quantile(values[resamples].mean(axis=1), [0.025, 0.975]))


def _assert_estimate(cell: str, mean: float, ci: tuple[float, float]) -> None:
    shown, low, high = _estimate(cell)
    assert shown == pytest.approx(mean, rel=5e-4)  # 4 significant digits
    tolerance = 0.03 * (ci[1] - ci[0])  # Monte Carlo error of 10,000 resamples
    assert low == pytest.approx(ci[0], rel=5e-3, abs=tolerance) and high == pytest.approx(
        ci[1], rel=5e-3, abs=tolerance
    )


def test_report_cli_writes_the_tables_csv_and_figures(sweep, tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "pgnn.report", str(sweep), "--out", str(tmp_path)],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == str(tmp_path / "REPORT.md")
    text = (tmp_path / "REPORT.md").read_text()
    assert "24 of 24 expected jobs finished: complete." in text
    rows = list(csv.DictReader((tmp_path / "results.csv").open()))
    assert len(rows) == 24
    flat_ffnn = sorted(
        (int(r["seed"]), float(r["mse"])) for r in rows if (r["scenario"], r["model"]) == ("flat", "ffnn")
    )
    assert flat_ffnn == list(enumerate(MSE[("flat", "ffnn")]))
    assert (tmp_path / "table1.png").read_bytes()[:4] == b"\x89PNG" and "![table1.png](table1.png)" in text


def test_each_cell_is_the_mean_and_bootstrap_ci_over_seeds_beside_the_paper(sweep, tmp_path):
    text = report([sweep], tmp_path).read_text()
    for scenario, label, model, paper in (
        ("flat", "Flat plane", "ffnn", "1.744"),
        ("flat", "Flat plane", "pgnn", "0.221"),
        ("incline", "45° plane", "ffnn", "4.880"),
    ):
        cells = _cells(text, f"| {label} | {model.upper()} |")
        mse = MSE[(scenario, model)]
        _assert_estimate(cells[2], np.mean(mse), _exact_bootstrap_ci(mse))
        assert cells[3] == "6" and cells[4] == paper  # seeds, and the paper's value beside ours
        contact = [_test_metrics(scenario, model, s)["mse_contact"] for s in SEEDS]
        _assert_estimate(cells[5], np.mean(contact), _exact_bootstrap_ci(contact))
        rate = [_test_metrics(scenario, model, s)["violation_rate"] for s in SEEDS]
        _assert_estimate(cells[7], np.mean(rate), _exact_bootstrap_ci(rate))
        assert cells[8] == "0.25 [0.25, 0.25]"  # the same on every seed: the CI of a constant
    assert "no runs (**incomplete**)" in _cells(text, "| All data | FFNN |")[2]  # a row of Table 1 not run


def test_the_paired_ratio_has_its_bootstrap_ci_wilcoxon_p_and_verdict(sweep, tmp_path):
    text = report([sweep], tmp_path).read_text()
    for label, scenario, paper, verdict in (
        ("Flat plane", "flat", "7.89", "PGNN lower"),
        ("45° plane", "incline", "17.81", "not resolved"),
    ):
        logs = np.log(MSE[(scenario, "ffnn")]) - np.log(MSE[(scenario, "pgnn")])
        cells = _ratio_cells(text, label)
        shown, low, high = _estimate(cells[1])
        low_log, high_log = _exact_bootstrap_ci(logs)
        tolerance = 0.03 * (np.exp(high_log) - np.exp(low_log))
        assert shown == pytest.approx(np.exp(logs.mean()), rel=5e-3)  # geometric mean of the per-seed ratios
        assert low == pytest.approx(np.exp(low_log), rel=5e-3, abs=tolerance)
        assert high == pytest.approx(np.exp(high_log), rel=5e-3, abs=tolerance)
        assert cells[2] == "6" and float(cells[3]) == pytest.approx(brute_force_wilcoxon(list(logs)), rel=5e-3)
        assert cells[4] == verdict and cells[5] == paper
    assert float(_ratio_cells(text, "Flat plane")[3]) == pytest.approx(2 / 64, rel=5e-3)  # all 6 one way
    words = text.split("In words:", 1)[1].split("\n## ", 1)[0]
    assert "- Flat plane: PGNN lower (FFNN / PGNN " in words and ", p = 0.0312, 6 seeds)" in words
    assert "- 45° plane: not resolved (FFNN / PGNN " in words
    assert "resolved when the CI excludes 1 and p < 0.05" in text  # the rule is stated


def test_a_metric_missing_for_a_seed_shows_its_n(sweep, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(sweep, copy)
    path = copy / "flat" / "ffnn" / "constant_50" / "seed2" / "results.json"
    results = json.loads(path.read_text())
    results["test"]["mse_free"] = None  # as train.py writes a NaN
    path.write_text(json.dumps(results))
    text = report([copy], tmp_path / "report").read_text()
    cells = _cells(text, "| Flat plane | FFNN |")
    free = [0.7 * m for s, m in enumerate(MSE[("flat", "ffnn")]) if s != 2]
    assert cells[3] == "6" and cells[6].endswith(" (n = 5)")
    _assert_estimate(cells[6].removesuffix(" (n = 5)"), np.mean(free), _exact_bootstrap_ci(free))


def test_missing_job_is_reported_incomplete_not_averaged(sweep, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(sweep, copy)
    (copy / "flat" / "pgnn" / "constant_50" / "seed1" / "results.json").unlink()
    text = report([copy], tmp_path / "report").read_text()
    assert "23 of 24 expected jobs finished: **INCOMPLETE**" in text
    assert "started but left no results.json" in text and "(flat, pgnn, seed 1)" in text
    cells = _cells(text, "| Flat plane | PGNN |")
    assert cells[3] == "5 of 6 (**incomplete**)"
    kept = [m for s, m in enumerate(MSE[("flat", "pgnn")]) if s != 1]
    _assert_estimate(cells[2], np.mean(kept), _exact_bootstrap_ci(kept))
    assert _ratio_cells(text, "Flat plane")[2] == "5"  # the ratio pairs the 5 seeds left


def test_a_job_found_in_two_sweeps_is_counted_once(sweep, tmp_path):
    again = tmp_path / "again"  # e.g. Table 1 and the λ ablation both hold constant λ = 50
    shutil.copytree(sweep, again)
    text = report([sweep, again], tmp_path / "report").read_text()
    assert "48 of 48 expected jobs finished: complete." in text
    assert "24 runs repeat a setting and seed already found; each is counted once:" in text
    assert text.count("(same test MSE)") == 24
    assert _cells(text, "| Flat plane | PGNN |")[3] == "6"  # seeds 0-5, not each twice
    assert len(list(csv.DictReader((tmp_path / "report" / "results.csv").open()))) == 24


def test_lambda_ablation_table_and_figures_beside_the_ffnn_baseline(sweep, ablation, tmp_path):
    text = report([ablation, sweep], tmp_path).read_text()
    assert "28 of 28 expected jobs finished: complete." in text  # constant λ = 50, seed 0 is in both
    section = text.split("## λ-schedule ablation", 1)[1].split("\n## ", 1)[0]
    rows = [_cells(line, "|") for line in section.splitlines() if line.startswith("| Flat plane |")]
    assert [row[1:3] for row in rows] == [
        ["FFNN (no penalty)", "—"],
        ["`cold(off_epochs=10.0, ramp_epochs=10.0, value=1.0)`", "1"],
        ["`cold(off_epochs=10.0, ramp_epochs=10.0, value=50.0)`", "50"],
        ["`constant(value=1.0)`", "1"],
        ["`constant(value=50.0)`", "50"],
    ]
    assert rows[1][3] == f"{MSE[('flat', 'pgnn')][0] * 1.5:.4g}" and rows[1][4] == "1"  # one seed: its value alone
    assert rows[-1][4] == "6"  # constant 50: seed 0 from both sweeps once, seeds 1-5 from Table 1's
    assert _cells(text, "| Flat plane | PGNN |")[3] == "6"  # Table 1's row is the paper's schedule, not another λ
    for name in ("ablation_mse_vs_lambda.png", "ablation_tradeoff.png"):
        assert (tmp_path / name).read_bytes()[:4] == b"\x89PNG" and f"![{name}]({name})" in text


def test_a_penalty_variant_is_reported_apart_from_the_papers_pgnn(sweep, tmp_path):
    variant = tmp_path / "second_order"
    shutil.copytree(sweep, variant)
    for path in variant.glob("flat/pgnn/*/*/results.json"):
        results = json.loads(path.read_text())
        results["penalty"]["second_order"] = True  # as model.loss.second_order=true writes it
        path.write_text(json.dumps(results))
    text = report([sweep, variant], tmp_path / "report").read_text()
    repeats = [line for line in text.splitlines() if " repeats `" in line]
    assert len(repeats) == 18 and not any("/flat/pgnn/" in line for line in repeats)  # all but the variant
    assert _cells(text, "| Flat plane | PGNN |")[3] == "6"  # the paper's first-order PGNN only
    other = _cells(text, "| flat | pgnn (second-order) |", section="Other runs")
    assert other[2] == "`constant(value=50.0)`" and other[4] == "6"
    _assert_estimate(other[3], np.mean(MSE[("flat", "pgnn")]), _exact_bootstrap_ci(MSE[("flat", "pgnn")]))


def test_the_report_names_no_absolute_path(sweep, ablation, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(sweep, copy)
    (copy / "incline" / "ffnn" / "constant_50" / "seed3" / "results.json").unlink()  # an unfinished job is listed
    (copy / "flat" / "ffnn" / "constant_50" / "seed4" / "results.json").write_text("{")  # and an unusable file
    out = tmp_path / "report"
    text = report([ablation, copy], out).read_text()
    common = pathlib.Path(os.path.commonpath([ablation, copy]))
    for absolute in (str(common), str(tmp_path), str(REPO), str(pathlib.Path.home())):
        assert absolute not in text
    assert not re.search(r"`/", text)  # no quoted path starts at the root
    ours, theirs = copy.relative_to(common).as_posix(), ablation.relative_to(common).as_posix()
    assert f"Sources: `{theirs}`, `{ours}`" in text
    assert f"- `{ours}/incline/ffnn/constant_50/seed3` (incline, ffnn, seed 3)" in text  # started, no results
    assert f"- `{ours}/flat/ffnn/constant_50/seed4/results.json`: " in text  # unusable
    job = "flat/pgnn/constant_50/seed0"
    assert f"- `{ours}/{job}` repeats `{theirs}/{job}` (same test MSE)" in text
    paths = [row["path"] for row in csv.DictReader((out / "results.csv").open())]
    assert paths and all(not p.startswith("/") and (common / p / "results.json").is_file() for p in paths)


def test_report_on_a_directory_without_results_fails_clearly(tmp_path, capsys):
    for directory, message in ((tmp_path, "no results.json under"), (tmp_path / "nope", "does not exist")):
        with pytest.raises(SystemExit) as exit_:
            main([str(directory)])
        assert exit_.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "REPORT.md").exists()


def test_a_cell_shows_mean_and_ci_and_a_single_seed_its_value_alone():
    assert Stat.of([0.0021]).format() == "0.0021"
    # two values: the resampled means are 0.001, 0.002, 0.002, 0.003 (1/4 each): the 2.5 % and 97.5 % quantiles
    assert Stat.of([0.001, 0.003]).format() == "0.002 [0.001, 0.003]"
    assert Stat.of([None]).format() == "—"


@pytest.mark.slow  # generates a tiny dataset (~9 s, shared with the other training tests of a session)
def test_report_reads_what_training_writes(tmp_path, data_dir):
    """Real tiny runs (FFNN and PGNN, one seed, one epoch): the table's cells are their results.json values."""
    from test_train import make_cfg  # here: the other tests need no training code

    from pgnn.train import train

    mse = {}
    for model in ("ffnn", "pgnn"):
        results, _ = train(make_cfg(tmp_path / "runs" / model, data_dir, f"model={model}", "trainer.max_epochs=1"))
        mse[model] = json.loads((tmp_path / "runs" / model / "results.json").read_text())["test"]["mse"]
        assert results["test"]["mse"] == mse[model]
    text = report([tmp_path / "runs"], tmp_path / "report").read_text()
    assert "2 finished runs" in text
    for model in ("ffnn", "pgnn"):
        cells = _cells(text, f"| Flat plane | {model.upper()} |")
        assert float(cells[2]) == pytest.approx(mse[model], rel=5e-4) and cells[3] == "1"  # one seed: no interval
    ratio = _ratio_cells(text, "Flat plane")
    assert float(ratio[1]) == pytest.approx(mse["ffnn"] / mse["pgnn"], rel=5e-3)
    assert ratio[2] == "1" and ratio[3] == "1" and ratio[4] == "not resolved"
