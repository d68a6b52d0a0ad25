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
from helpers.configs import make_cfg
from helpers.paths import REPO
from helpers.result_files import PAPER_SCHEDULE, write_job, write_multirun, write_rollouts
from helpers.statistics import brute_force_wilcoxon

from pgnn.report import main, report
from pgnn.reporting.figures import DPI
from pgnn.reporting.tables import METRICS, Stat, model_sort_key
from pgnn.results import RESULTS_FILE, ROLLOUTS_FILE

SEEDS = range(6)
# Average test MSE per seed. PGNN is lower than FFNN on every flat seed (resolved: 6 seeds, p = 2/64),
# and either way on the incline (not resolved).
MSE = {
    ("flat", "ffnn"): [0.0021, 0.0017, 0.0030, 0.0019, 0.0025, 0.0023],
    ("flat", "pgnn"): [0.0011, 0.0010, 0.0014, 0.0011, 0.0017, 0.0013],
    ("incline", "ffnn"): [0.0042, 0.0051, 0.0038, 0.0047, 0.0044, 0.0040],
    ("incline", "pgnn"): [0.0035, 0.0062, 0.0036, 0.0052, 0.0039, 0.0046],
}
# nMSE per seed: PGNN lower on every flat seed, FFNN lower on every incline seed (both resolved: the
# verdict is drawn from nMSE, where the standardised MSE above leaves the incline unresolved).
NMSE = {
    ("flat", "ffnn"): [0.52, 0.45, 0.61, 0.48, 0.57, 0.55],
    ("flat", "pgnn"): [0.28, 0.25, 0.35, 0.27, 0.42, 0.33],
    ("incline", "ffnn"): [0.21, 0.26, 0.19, 0.24, 0.22, 0.20],
    ("incline", "pgnn"): [0.25, 0.30, 0.23, 0.27, 0.26, 0.24],
}
VIOLATION_RATE_TRUE = 0.25  # a property of the test data: the same for every run


def _test_metrics(scenario: str, model: str, seed: int) -> dict:
    mse, nmse = MSE[(scenario, model)][seed], NMSE[(scenario, model)][seed]
    return {
        "nmse": nmse,
        "nmse_per_joint": [nmse] * 7,
        "mse_phys": _mse_phys(mse, seed),
        "mse_phys_per_joint": [_mse_phys(mse, seed)] * 7,
        "mse": mse,
        "mse_contact": 1.2 * mse + 1e-4 * seed,
        "mse_free": 0.7 * mse,
        "violation_rate": (0.1 + 0.02 * seed) if model == "ffnn" else 0.001 * seed,
        "violation_rate_true": VIOLATION_RATE_TRUE,
        "violation_mean": 1e-3,
    }


def _mse_phys(mse: float, seed: int) -> float:
    return 900 * mse * (1 + 0.1 * seed)  # rad²/s⁴


@pytest.fixture(scope="module")
def sweep(tmp_path_factory) -> pathlib.Path:
    """Table 1's flat and 45° rows: FFNN and PGNN (constant λ = 50), 6 seeds each."""
    root = tmp_path_factory.mktemp("sweep") / "table1"
    for (scenario, model), seed in itertools.product(MSE, SEEDS):
        write_job(root, scenario, model, seed, _test_metrics(scenario, model, seed))
    write_multirun(root, "scenario=flat,incline", "model=ffnn,pgnn", "seed=0,1,2,3,4,5")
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
        write_job(root, "flat", "pgnn", 0, test, schedule)
    write_multirun(root, "model=pgnn", "lambda_schedule=constant,cold", "lambda_imp=1,50", "seed=0")
    return root


# Baselines and models beyond FFNN/PGNN: (scenario, model) -> nMSE per seed (seeds 0, 1, ...). The constant
# predictor is deterministic, run once; "hybrid" and "projected" stand for models this report does not know.
OTHER_NMSE = {
    ("flat", "constant"): [1.02],
    ("incline", "constant"): [1.07],
    ("flat", "linear"): [0.81, 0.84, 0.79],
    ("incline", "linear"): [0.66, 0.71, 0.69],
    ("flat", "hybrid"): [0.31, 0.29, 0.33, 0.30, 0.36, 0.32],
    ("flat", "projected"): [0.21, 0.22, 0.24, 0.20, 0.23, 0.25],
}


def _other_metrics(scenario: str, model: str, seed: int) -> dict:
    nmse = OTHER_NMSE[(scenario, model)][seed]
    return {"nmse": nmse, "mse_phys": 3.0 * nmse, "mse": 0.005 * nmse, "violation_rate": 0.5, "mse_free": 0.1}


@pytest.fixture(scope="module")
def baselines(tmp_path_factory) -> pathlib.Path:
    """Constant and linear baselines on the flat and 45° planes, and two other models on the flat plane."""
    root = tmp_path_factory.mktemp("baselines") / "baselines"
    for (scenario, model), values in OTHER_NMSE.items():
        for seed in range(len(values)):
            test = _other_metrics(scenario, model, seed)
            write_job(root, scenario, model, seed, test, penalty=model != "constant")
    return root


# Table 2: (scenario, model) -> (standardised MSE, nMSE) per seed. Flat → 45° standardises with the flat
# plane's small q̈ variance: a large standardised MSE for an nMSE near 1.
TRANSFER = {
    ("flat_to_incline", "ffnn"): ([2100.0, 1800.0, 2500.0], [3.1, 2.6, 3.9]),
    ("flat_to_incline", "pgnn"): ([1300.0, 1450.0, 1380.0], [2.0, 2.1, 2.2]),
    ("incline_to_flat", "ffnn"): ([46.0, 31.0, 62.0], [520.0, 340.0, 700.0]),
    ("incline_to_flat", "pgnn"): ([49.0, 40.0, 58.0], [560.0, 430.0, 610.0]),
}
TRANSFER_ENVS = {
    "flat_to_incline": (["flat_horizontal"], ["incline_horizontal"]),
    "incline_to_flat": (["incline_horizontal"], ["flat_horizontal"]),
}


@pytest.fixture(scope="module")
def transfer(tmp_path_factory) -> pathlib.Path:
    """Table 2's rows: FFNN and PGNN trained on one plane and tested on the other, 3 seeds each."""
    root = tmp_path_factory.mktemp("transfer") / "table2"
    for (scenario, model), (mse, nmse) in TRANSFER.items():
        for seed in range(3):
            test = {"nmse": nmse[seed], "mse_phys": 10 * nmse[seed], "mse": mse[seed], "violation_rate": 0.1}
            write_job(root, scenario, model, seed, test, envs=TRANSFER_ENVS[scenario])
    return root


def _section(text: str, section: str) -> str:
    return text.split(f"## {section}", 1)[1].split("\n## ", 1)[0]


def _cells(text: str, start: str, section: str | None = None) -> list[str]:
    """The cells of the first table row starting with ``start`` (in ``## section`` when given)."""
    if section is not None:
        text = text.split(f"## {section}", 1)[1].split("\n## ", 1)[0]
    line = next(line for line in text.splitlines() if line.startswith(start))
    return [cell.strip() for cell in line.strip().strip("|").split("|")]


def _ratio_cells(text: str, label: str, section: str = "Table 1") -> list[str]:
    """Environment, ours (nMSE), seeds, Wilcoxon p, verdict, ours (standardised), paper: a paired-ratio row."""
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
    header = _cells(_section(text, "Table 1"), "| Environment |")
    assert header[2:7] == ["nMSE", "MSE phys (rad²/s⁴)", "MSE (paper's standardisation)", "paper", "seeds"]
    for scenario, label, model, paper in (
        ("flat", "Flat plane", "ffnn", "1.744"),
        ("flat", "Flat plane", "pgnn", "0.221"),
        ("incline", "45° plane", "ffnn", "4.880"),
    ):
        cells = _cells(text, f"| {label} | {model.upper()} |")
        nmse, mse = NMSE[(scenario, model)], MSE[(scenario, model)]
        phys = [_mse_phys(m, s) for s, m in enumerate(mse)]
        _assert_estimate(cells[2], np.mean(nmse), _exact_bootstrap_ci(nmse))  # nMSE leads
        _assert_estimate(cells[3], np.mean(phys), _exact_bootstrap_ci(phys))
        _assert_estimate(cells[4], np.mean(mse), _exact_bootstrap_ci(mse))  # the standardised MSE ...
        assert cells[5] == paper and cells[6] == "6"  # ... beside the paper's value; seeds
        contact = [_test_metrics(scenario, model, s)["mse_contact"] for s in SEEDS]
        _assert_estimate(cells[7], np.mean(contact), _exact_bootstrap_ci(contact))
        rate = [_test_metrics(scenario, model, s)["violation_rate"] for s in SEEDS]
        _assert_estimate(cells[9], np.mean(rate), _exact_bootstrap_ci(rate))
        assert cells[10] == "0.25 [0.25, 0.25]"  # the same on every seed: the CI of a constant
    assert "no runs (**incomplete**)" in _cells(text, "| All data | FFNN |")[2]  # a row of Table 1 not run
    assert "\nNo baseline was run for this table (none of `model=constant`, " in _section(text, "Table 1")


def test_the_paired_ratio_has_its_bootstrap_ci_wilcoxon_p_and_verdict(sweep, tmp_path):
    text = report([sweep], tmp_path).read_text()
    for label, scenario, paper, verdict in (
        ("Flat plane", "flat", "7.89", "PGNN lower"),
        ("45° plane", "incline", "17.81", "FFNN lower"),  # on nMSE; the standardised MSE would not resolve it
    ):
        logs = np.log(NMSE[(scenario, "ffnn")]) - np.log(NMSE[(scenario, "pgnn")])
        cells = _ratio_cells(text, label)
        shown, low, high = _estimate(cells[1])
        low_log, high_log = _exact_bootstrap_ci(logs)
        tolerance = 0.03 * (np.exp(high_log) - np.exp(low_log))
        assert shown == pytest.approx(np.exp(logs.mean()), rel=5e-3)  # geometric mean of the per-seed ratios
        assert low == pytest.approx(np.exp(low_log), rel=5e-3, abs=tolerance)
        assert high == pytest.approx(np.exp(high_log), rel=5e-3, abs=tolerance)
        assert cells[2] == "6" and float(cells[3]) == pytest.approx(brute_force_wilcoxon(list(logs)), rel=5e-3)
        assert cells[4] == verdict and cells[6] == paper
        standardised = np.log(MSE[(scenario, "ffnn")]) - np.log(MSE[(scenario, "pgnn")])
        assert _estimate(cells[5])[0] == pytest.approx(np.exp(standardised.mean()), rel=5e-3)  # beside the paper's
    assert float(_ratio_cells(text, "Flat plane")[3]) == pytest.approx(2 / 64, rel=5e-3)  # all 6 one way
    words = text.split("In words:", 1)[1].split("\n## ", 1)[0]
    assert "- Flat plane, nMSE: PGNN lower (FFNN / PGNN " in words and ", p = 0.0312, 6 seeds)" in words
    assert "- 45° plane, nMSE: FFNN lower (FFNN / PGNN " in words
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
    assert cells[6] == "6" and cells[8].endswith(" (n = 5)")
    _assert_estimate(cells[8].removesuffix(" (n = 5)"), np.mean(free), _exact_bootstrap_ci(free))


def test_missing_job_is_reported_incomplete_not_averaged(sweep, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(sweep, copy)
    (copy / "flat" / "pgnn" / "constant_50" / "seed1" / "results.json").unlink()
    text = report([copy], tmp_path / "report").read_text()
    assert "23 of 24 expected jobs finished: **INCOMPLETE**" in text
    assert "started but left no results.json" in text and "(flat, pgnn, seed 1)" in text
    cells = _cells(text, "| Flat plane | PGNN |")
    assert cells[6] == "5 of 6 (**incomplete**)"
    kept = [m for s, m in enumerate(NMSE[("flat", "pgnn")]) if s != 1]
    _assert_estimate(cells[2], np.mean(kept), _exact_bootstrap_ci(kept))
    assert _ratio_cells(text, "Flat plane")[2] == "5"  # the ratio pairs the 5 seeds left


def test_a_job_found_in_two_sweeps_is_counted_once(sweep, tmp_path):
    again = tmp_path / "again"  # e.g. Table 1 and the λ ablation both hold constant λ = 50
    shutil.copytree(sweep, again)
    text = report([sweep, again], tmp_path / "report").read_text()
    assert "48 of 48 expected jobs finished: complete." in text
    assert "24 runs repeat a setting and seed already found; each is counted once:" in text
    assert text.count("(same test MSE)") == 24
    assert _cells(text, "| Flat plane | PGNN |")[6] == "6"  # seeds 0-5, not each twice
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
    assert rows[1][4] == f"{MSE[('flat', 'pgnn')][0] * 1.5:.4g}" and rows[1][5] == "1"  # one seed: its value alone
    assert rows[1][3] == f"{NMSE[('flat', 'pgnn')][0]:.4g}"  # nMSE first
    assert rows[-1][5] == "6"  # constant 50: seed 0 from both sweeps once, seeds 1-5 from Table 1's
    assert _cells(text, "| Flat plane | PGNN |")[6] == "6"  # Table 1's row is the paper's schedule, not another λ
    assert "\nNo baseline was run for this table" in section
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
    assert _cells(text, "| Flat plane | PGNN |")[6] == "6"  # the paper's first-order PGNN only
    variant = _cells(text, "| Flat plane | PGNN (second-order) |", section="Table 1")  # its own row
    assert variant[6] == "6" and variant[5] == "—"  # the paper has no such row
    _assert_estimate(variant[4], np.mean(MSE[("flat", "pgnn")]), _exact_bootstrap_ci(MSE[("flat", "pgnn")]))
    assert _cells(text, "| 45° plane | PGNN (second-order) |")[2] == "no runs"  # run on the flat plane only
    assert "## Other runs" not in text  # every run is in a table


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


def test_baselines_and_other_models_get_their_own_rows_in_order(sweep, baselines, ablation, tmp_path):
    text = report([sweep, baselines, ablation], tmp_path).read_text()
    table = _section(text, "Table 1").split("Paired ratio", 1)[0]
    flat = [_cells(line, "|") for line in table.splitlines() if line.startswith("| Flat plane |")]
    # baselines first, then the paper's models, then the rest alphabetically (not "hybrid" before "linear")
    order = ["constant (baseline)", "linear (baseline)", "FFNN", "PGNN", "hybrid", "projected"]
    assert [row[1] for row in flat] == order
    incline = [_cells(line, "|") for line in table.splitlines() if line.startswith("| 45° plane |")]
    assert [row[1] for row in incline] == order  # a model of the table gets a row in every environment ...
    assert incline[4][2] == "no runs" and incline[4][6] == "0"  # ... saying where it was not run
    all_data = [_cells(line, "|")[1:3] for line in table.splitlines() if line.startswith("| All data |")]
    assert all_data == [["FFNN", "no runs (**incomplete**)"], ["PGNN", "no runs (**incomplete**)"]]  # nothing run
    constant = _cells(table, "| Flat plane | constant (baseline) |")
    assert constant[2] == "1.02" and constant[5] == "—" and constant[6] == "1"  # one run: complete, no interval
    linear = _cells(table, "| 45° plane | linear (baseline) |")
    values = OTHER_NMSE[("incline", "linear")]
    # three values: the percentile bootstrap interval is their range
    assert linear[2] == f"{np.mean(values):.4g} [{min(values):.3g}, {max(values):.3g}]" and linear[6] == "3"
    phys, mse = (np.mean([_other_metrics("incline", "linear", s)[k] for s in range(3)]) for k in ("mse_phys", "mse"))
    assert _estimate(linear[3])[0] == pytest.approx(phys, rel=5e-4)
    assert _estimate(linear[4])[0] == pytest.approx(mse, rel=5e-4)
    projected = _cells(table, "| Flat plane | projected |")
    values = OTHER_NMSE[("flat", "projected")]
    _assert_estimate(projected[2], np.mean(values), _exact_bootstrap_ci(values))
    assert projected[6] == "6" and projected[8] == "0.1 [0.1, 0.1]"  # MSE free
    _assert_estimate(
        _cells(table, "| Flat plane | FFNN |")[2],
        np.mean(NMSE[("flat", "ffnn")]),
        _exact_bootstrap_ci(NMSE[("flat", "ffnn")]),
    )
    assert "No baseline was run" not in table
    section = _section(text, "λ-schedule ablation")  # the baselines beside FFNN there too
    rows = [_cells(line, "|")[1] for line in section.splitlines() if line.startswith("| Flat plane |")]
    assert rows[:3] == ["constant (baseline)", "linear (baseline)", "FFNN (no penalty)"]
    assert "No baseline was run" not in section and "## Other runs" not in text
    assert _ratio_cells(text, "Flat plane")[2] == "6"  # the ratio is still FFNN / PGNN
    rows = list(csv.DictReader((tmp_path / "results.csv").open()))
    assert {r["model"] for r in rows} == {"constant", "linear", "ffnn", "pgnn", "hybrid", "projected"}
    assert {r["group_members"] for r in rows} == {"1"}


def test_model_order_is_baselines_then_the_papers_then_alphabetical():
    names = ["projected", "pgnn (second-order)", "pgnn", "ffnn", "rigid_body", "hybrid", "linear", "constant"]
    assert sorted(names, key=model_sort_key) == [
        "constant",
        "linear",
        "rigid_body",
        "ffnn",
        "pgnn",
        "hybrid",
        "pgnn (second-order)",
        "projected",
    ]


def test_table2_explains_the_two_scales_with_these_runs_factors(sweep, transfer, tmp_path):
    text = report([sweep, transfer], tmp_path).read_text()
    table = _section(text, "Table 2")
    cells = _cells(table, "| Flat → 45° | FFNN |")
    mse, nmse = TRANSFER[("flat_to_incline", "ffnn")]
    assert _estimate(cells[2])[0] == pytest.approx(np.mean(nmse), rel=5e-4)
    assert _estimate(cells[4])[0] == pytest.approx(np.mean(mse), rel=5e-4) and cells[5] == "5.633"
    assert "\nNo baseline was run for this table" in table
    paragraph = next(line for line in table.splitlines() if line.startswith("Reading Table 2:"))
    assert "*training* environment" in paragraph and "1 is the score of always predicting the test mean" in paragraph
    for scenario, label in (("flat_to_incline", "Flat → 45°"), ("incline_to_flat", "45° → flat")):
        runs = [TRANSFER[(scenario, m)] for m in ("ffnn", "pgnn")]
        factor = np.exp(np.mean([np.log(a / b) for mse, nmse in runs for a, b in zip(mse, nmse, strict=True)]))
        train, test = (envs[0] for envs in TRANSFER_ENVS[scenario])
        match = re.search(rf"about (\S+) for {label} \(6 runs; trained on `{train}`, tested on `{test}`\)", paragraph)
        assert match and float(match[1]) == pytest.approx(factor, rel=0.05), paragraph  # 2 significant digits
    within = [
        np.exp(np.mean([np.log(MSE[(sc, m)][s] / NMSE[(sc, m)][s]) for m in ("ffnn", "pgnn") for s in SEEDS]))
        for sc in ("flat", "incline")
    ]
    match = re.search(r"against (\S+) to (\S+) in Table 1", paragraph)
    assert match and [float(g) for g in match.groups()] == pytest.approx(sorted(within), rel=0.05)
    assert "Reading Table 2" not in _section(text, "Table 1")


def test_results_without_nmse_still_render(sweep, transfer, tmp_path):
    old = tmp_path / "old"
    for source in (sweep, transfer):
        shutil.copytree(source, old / source.name)
    for path in old.rglob("results.json"):
        results = json.loads(path.read_text())
        for key in ("nmse", "nmse_per_joint", "mse_phys", "mse_phys_per_joint"):
            results["test"].pop(key, None)
        del results["group"], results["penalty"]["kind"]  # older still: no group, no penalty kind
        results.pop("train_envs", None)
        path.write_text(json.dumps(results))
    text = report([old], tmp_path / "report").read_text()
    cells = _cells(text, "| Flat plane | FFNN |")
    assert cells[2] == "—" and cells[3] == "—" and cells[6] == "6"
    _assert_estimate(cells[4], np.mean(MSE[("flat", "ffnn")]), _exact_bootstrap_ci(MSE[("flat", "ffnn")]))
    ratio = _ratio_cells(text, "Flat plane")
    assert ratio[1] == "—" and ratio[2] == "0" and ratio[4] == "no nMSE in these results"
    logs = np.log(MSE[("flat", "ffnn")]) - np.log(MSE[("flat", "pgnn")])
    assert _estimate(ratio[5])[0] == pytest.approx(np.exp(logs.mean()), rel=5e-3)  # the standardised ratio stays
    assert "- Flat plane: no nMSE in these results (written before nMSE was recorded): no verdict" in text
    assert "These results have no nMSE (written before it was recorded)" in _section(text, "Table 2")
    rows = list(csv.DictReader((tmp_path / "report" / "results.csv").open()))
    assert rows and all(r["nmse"] == "" and r["group_members"] == "" for r in rows)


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


def test_report_reads_what_training_writes(tmp_path, data_dir):
    """Real tiny runs (FFNN and PGNN, one seed, one epoch): the table's cells are their results.json values."""
    from pgnn.training import train

    tests = {}
    for model in ("ffnn", "pgnn"):
        results, _ = train(make_cfg(tmp_path / "runs" / model, data_dir, f"model={model}", "trainer.max_epochs=1"))
        tests[model] = json.loads((tmp_path / "runs" / model / "results.json").read_text())["test"]
        assert results["test"]["mse"] == tests[model]["mse"]
    text = report([tmp_path / "runs"], tmp_path / "report").read_text()
    assert "2 finished runs" in text
    header = _cells(text, "| Environment |", "Table 1")
    for model in ("ffnn", "pgnn"):
        cells = dict(zip(header, _cells(text, f"| Flat plane | {model.upper()} |"), strict=True))
        # every test metric training recorded is in its column (the control metrics too, where recorded)
        recorded = [k for k in METRICS if isinstance(tests[model].get(k), float) and METRICS[k] in cells]
        assert {"nmse", "mse_phys", "mse"} <= set(recorded)
        control = ("nmse_pooled", "tip_acc_rms", "tau_jacobian_error", "off_path_nmse", "tip_acc_normal_rms")
        assert all(k in recorded for k in control if isinstance(tests[model].get(k), float))
        for key in recorded:
            assert float(cells[METRICS[key]]) == pytest.approx(tests[model][key], rel=5e-4), key
        assert cells["seeds"] == "1"  # one seed: no interval
    ratio = _ratio_cells(text, "Flat plane")
    assert float(ratio[1]) == pytest.approx(tests["ffnn"]["nmse"] / tests["pgnn"]["nmse"], rel=5e-3)
    assert float(ratio[5]) == pytest.approx(tests["ffnn"]["mse"] / tests["pgnn"]["mse"], rel=5e-3)
    assert ratio[2] == "1" and ratio[3] == "1" and ratio[4] == "not resolved"


# Closed-loop rollouts (rollouts.json "mean" per run) on the flat plane, per seed; None: undefined (a run
# whose every trajectory blew up has no tracking RMS). PGNN's seed 5 has no rollouts.json.
TRACKING_MM = {"ffnn": [12.0, 15.5, 9.8, 20.0, 11.0, 13.0], "pgnn": [4.1, 5.2, None, 3.9, 6.0], "rigid_body": [1.3]}
PENETRATION_MM = {"ffnn": [3.1, 2.7, 4.0, 3.3, 2.9, 3.6], "pgnn": [0.9, 1.1, 2.5, 0.8, 1.0], "rigid_body": [1.6]}
DIVERGED = {"ffnn": [0.5, 0.5, 1.0, 0.5, 0.0, 0.5], "pgnn": [0.0, 0.0, 1.0, 0.0, 0.0], "rigid_body": [0.0]}
REFERENCE_PENETRATION = 0.42  # MuJoCo's own, on the same test trajectories: the same for every run


def _rollout_mean(model: str, seed: int) -> dict:
    scale = {"ffnn": 2.0, "pgnn": 1.0, "rigid_body": 0.5}[model] * (1 + 0.1 * seed)
    return {
        "tracking_rms_mm": TRACKING_MM[model][seed],
        "tracking_max_mm": None,
        "penetration_max_mm": PENETRATION_MM[model][seed],
        "penetration_integral_mm_s": 0.3 * PENETRATION_MM[model][seed],
        "reference_penetration_max_mm": REFERENCE_PENETRATION,
        "reference_penetration_integral_mm_s": 0.1,
        "time_to_divergence_s": None,
        "diverged_fraction": DIVERGED[model][seed],
        "blew_up_fraction": 0.0,
        "open_loop_q_rms_rad": {"1": 1e-6 * scale, "10": 1e-4 * scale, "100": 1e-2 * scale},
    }


def test_closed_loop_rollouts_table_is_the_mean_and_ci_over_seeds(sweep, tmp_path):
    assert "Closed-loop rollouts" not in report([sweep], tmp_path / "none").read_text()  # no rollouts: no table
    copy = tmp_path / "copy"
    shutil.copytree(sweep, copy)
    rigid = write_job(copy, "flat", "rigid_body", 0, {"nmse": 500.0, "mse": 400.0}, penalty=False)
    write_rollouts(rigid, _rollout_mean("rigid_body", 0))
    for model in ("ffnn", "pgnn"):
        for seed in range(len(TRACKING_MM[model])):
            write_rollouts(copy / "flat" / model / "constant_50" / f"seed{seed}", _rollout_mean(model, seed))
    stale = copy / "incline" / "ffnn" / "constant_50" / "seed0"  # rollouts of an earlier result in the directory
    subset = write_job(copy, "flat_subset", "ffnn", 0, {"nmse": 0.5, "mse": 0.4})  # data efficiency, no rollouts
    results = json.loads((subset / RESULTS_FILE).read_text())
    (subset / RESULTS_FILE).write_text(json.dumps({**results, "train_trajectories": 2}))
    write_rollouts(stale, _rollout_mean("ffnn", 0), checkpoint="/elsewhere/best-003.ckpt")
    write_job(copy, "flat", "pgnn", 0, {"nmse": 0.5, "mse": 0.4}, {"name": "constant", "value": 10})  # λ ablation
    out = tmp_path / "report"
    text = report([copy], out).read_text()
    section = _section(text, "Closed-loop rollouts")
    assert "computed-torque controller" in section and "h = 1 ms, MuJoCo's `implicitfast`" in section
    assert "once the tip is 5 cm from MuJoCo's tip" in section
    header = _cells(section, "| Environment |")
    assert header[2:6] == ["seeds", "trajectories per run", "tip tracking RMS (mm)", "max penetration (mm)"]
    assert header[6] == "max penetration, MuJoCo (mm)" and header[9:] == [
        "diverged fraction",
        "open-loop q RMS, 1 step (rad)",
        "open-loop q RMS, 10 steps (rad)",
        "open-loop q RMS, 100 steps (rad)",
    ]
    rows = [_cells(line, "|") for line in section.splitlines() if line.startswith("| Flat plane |")]
    assert [row[1] for row in rows] == ["rigid_body (baseline)", "FFNN", "PGNN"]  # Tables 1/2's order and labels
    assert not any(line.startswith("| 45° plane |") for line in section.splitlines())  # only a stale one there
    assert rows[0][2:5] == ["1", "2", "1.3"]  # one run: its value alone
    ffnn, pgnn = rows[1], rows[2]
    assert ffnn[2] == "6" and pgnn[2] == "5 of 6"  # PGNN's seed 5 has no rollouts
    for cells, model in ((ffnn, "ffnn"), (pgnn, "pgnn")):
        seeds = range(len(TRACKING_MM[model]))
        tracking = [v for v in TRACKING_MM[model] if v is not None]
        column = cells[4].removesuffix(" (n = 4)")
        assert (column != cells[4]) == (model == "pgnn")  # seed 2 blew up: 4 of the row's 5 runs
        _assert_estimate(column, np.mean(tracking), _exact_bootstrap_ci(tracking))
        for index, values in (
            (5, PENETRATION_MM[model]),
            (7, [0.3 * v for v in PENETRATION_MM[model]]),
            (9, DIVERGED[model]),
            (12, [_rollout_mean(model, s)["open_loop_q_rms_rad"]["100"] for s in seeds]),
        ):
            _assert_estimate(cells[index], np.mean(values), _exact_bootstrap_ci(values))
        assert cells[6] == "0.42 [0.42, 0.42]"  # the simulator's own penetration beside the model's
    missing = next(line for line in section.splitlines() if "have no rollouts.json" in line)
    assert missing.startswith("15 of 27 runs have no rollouts.json (1 of them an out-of-date one")
    assert "; 1 of them trained on fewer trajectories or on a fold other than 0; " in missing
    assert (
        "; 1 of them PGNN with a λ schedule other than the paper's (λ = 50 constant), as the λ ablation's are)"
        in missing
    )
    assert "`python -m pgnn.rollouts copy`" in missing
    rows = {(r["model"], r["seed"], r["scenario"]): r for r in csv.DictReader((out / "results.csv").open())}
    assert float(rows[("ffnn", "3", "flat")]["rollout_tracking_rms_mm"]) == TRACKING_MM["ffnn"][3]
    assert float(rows[("pgnn", "1", "flat")]["rollout_open_loop_q_rms_rad_10"]) == pytest.approx(1.1e-4)
    assert rows[("pgnn", "1", "flat")]["rollout_trajectories"] == "2"
    assert rows[("pgnn", "2", "flat")]["rollout_tracking_rms_mm"] == ""  # undefined for that run
    assert rows[("pgnn", "5", "flat")]["rollout_diverged_fraction"] == ""  # no rollouts.json
    assert rows[("ffnn", "0", "incline")]["rollout_diverged_fraction"] == ""  # a stale one is not read


# Runs that record the control metrics, excitation and prior error, on the flat plane:
# (model, excitation, prior_error) -> per seed (nmse_pooled, tip_acc_rms, tau_jacobian_error). FFNN and PGNN
# have no prior (prior_error null); rigid_body and the constant predictor are run once.
CONTROL = {
    ("constant", "none", None): [(1.0, 9.0, 1.0)],
    ("rigid_body", "none", 0.0): [(0.05, 0.3, 0.0)],
    ("rigid_body", "none", 0.1): [(0.09, 0.6, 0.1)],
    ("ffnn", "none", None): [(0.30, 2.0, 1.8), (0.36, 2.6, 1.7), (0.33, 2.3, 1.9)],
    ("pgnn", "none", None): [(0.28, 1.9, 1.75), (0.31, 2.1, 1.8), (0.30, 2.0, 1.85)],
    ("ffnn", "dither", None): [(0.20, 1.2, 0.4), (0.22, 1.3, 0.5), (0.25, 1.1, 0.45)],
    ("residual", "none", 0.0): [(0.010, 0.10, 0.02), (0.012, 0.12, 0.03), (0.011, 0.11, 0.025)],
    ("residual", "none", 0.1): [(0.020, 0.20, 0.10), (0.024, 0.25, 0.12), (0.022, 0.22, 0.11)],
}


def _control_metrics(model: str, excitation: str, prior, seed: int) -> dict:
    pooled, tip, jacobian = CONTROL[(model, excitation, prior)][seed]
    return {
        "nmse": 1e3 * pooled,  # ruled by the degenerate joint: nothing like the pooled one
        "nmse_pooled": pooled,
        "tip_acc_rms": tip,
        "tip_acc_normal_rms": 0.5 * tip,
        "tau_jacobian_error": jacobian,
        "off_path_nmse": 10 * pooled,
        "mse": 0.01 * pooled,
        "mse_phys": 3 * pooled,
        "violation_rate": 0.1,
    }


def _control_sweep(root: pathlib.Path) -> pathlib.Path:
    """CONTROL's runs (each (excitation, prior error) in its own directory) and Table 1's 45° runs of
    :data:`MSE` (seeds 0-2), which record none of the new keys (results written before them)."""
    for (model, excitation, prior), values in CONTROL.items():
        for seed in range(len(values)):
            where = root / f"{excitation}_{prior}"
            job = write_job(where, "flat", model, seed, _control_metrics(model, excitation, prior, seed))
            results = json.loads((job / RESULTS_FILE).read_text())
            results.update(excitation=excitation, prior_error=prior, penalty={**results["penalty"]})
            results["penalty"]["used"] = model == "pgnn"
            if model in ("constant", "rigid_body"):
                results["baseline"] = model
            if excitation == "dither":  # the dithered data set
                results["dataset_hashes"] = {"flat_horizontal": "dithered0123"}
            (job / RESULTS_FILE).write_text(json.dumps(results))
    for model, seed in itertools.product(("ffnn", "pgnn"), range(3)):
        write_job(root / "old", "incline", model, seed, _test_metrics("incline", model, seed))
    return root


def _column(text: str, section: str, header: str, row: str) -> str:
    """The cell of the table row starting with ``row`` under ``header`` (a column heading) in ``## section``."""
    headers = _cells(text, "| Environment |", section)
    return _cells(text, row, section)[headers.index(header)]


def _control_values(key: tuple, index: int) -> list[float]:
    return [v[index] for v in CONTROL[key]]


def _three_seed_ci(values) -> tuple[float, float]:
    """The 95 % percentile bootstrap CI of the mean of 3 values: their range (a resample of one value three
    times has probability 1/27 > 2.5 %, so each end's quantile is that extreme's mean, the value itself)."""
    assert len(values) == 3
    return min(values), max(values)


def test_the_control_metrics_lead_the_tables_and_runs_of_another_excitation_or_prior_are_apart(tmp_path):
    out = tmp_path / "report"
    text = report([_control_sweep(tmp_path / "control")], out).read_text()
    smooth, dither, prior = (f"Table 1 — learning discontinuous dynamics (regime `{k}`)" for k in (
        "smooth", "smooth, excitation dither", "smooth, prior error 0.1"))  # fmt: skip
    header = _cells(text, "| Environment |", smooth)
    assert header[2:9] == [
        "nMSE pooled",
        "tip acc. RMS (m/s²)",
        "nMSE",
        "MSE phys (rad²/s⁴)",
        "MSE (paper's standardisation)",
        "paper",
        "seeds",
    ]
    assert header[9:12] == ["∂q̈/∂τ error", "off-path nMSE", "tip normal acc. RMS, contact (m/s²)"]
    assert "The per-joint nMSE is kept, but does not rank models" in _section(text, smooth)
    for section, model, key in (
        (smooth, "FFNN", ("ffnn", "none", None)),  # not pooled with the dithered runs
        (dither, "FFNN", ("ffnn", "dither", None)),
        (smooth, "residual", ("residual", "none", 0.0)),  # not pooled with the perturbed prior's
        (prior, "residual", ("residual", "none", 0.1)),
    ):
        row = f"| Flat plane | {model} |"
        for heading, index in (("nMSE pooled", 0), ("tip acc. RMS (m/s²)", 1), ("∂q̈/∂τ error", 2)):
            values = _control_values(key, index)
            _assert_estimate(_column(text, section, heading, row), np.mean(values), _three_seed_ci(values))
        assert _column(text, section, "seeds", row) == "3"
    # the exact prior's and the perturbed one's rigid_body, one run each: its value alone
    assert _column(text, smooth, "nMSE pooled", "| Flat plane | rigid_body (baseline) |") == "0.05"
    assert _column(text, prior, "nMSE pooled", "| Flat plane | rigid_body (baseline) |") == "0.09"
    # models without a prior stand beside the perturbed prior's as they are (the same runs)
    for model in ("constant (baseline)", "FFNN", "PGNN"):
        row = f"| Flat plane | {model} |"
        assert _cells(text, row, prior)[2:] == _cells(text, row, smooth)[2:]
    assert _cells(text, "| Flat plane | PGNN |", dither)[2] == "no runs (**incomplete**)"
    # results written before the control metrics: — in their columns, the rest as before
    incline = "| 45° plane | FFNN |"
    assert _column(text, smooth, "nMSE pooled", incline) == "—" and _column(text, smooth, "∂q̈/∂τ error", incline) == "—"
    old = NMSE[("incline", "ffnn")][:3]
    _assert_estimate(_column(text, smooth, "nMSE", incline), np.mean(old), _three_seed_ci(old))
    # each FFNN / PGNN comparison once: the perturbed prior's sections show FFNN and PGNN, not a new comparison
    conditions = _section(text, "Conditions map")
    assert "`smooth, prior error 0.1`" not in conditions and "2 comparisons" in conditions
    beyond = _section(text, "Models beyond the penalty (regime `smooth, prior error 0.1`)")
    beyond_header = _cells(beyond, "| Environment |")
    assert beyond_header[4:6] == ["nMSE pooled", "constant (baseline) nMSE pooled"]
    residual = _cells(beyond, "| Flat plane | residual |")
    assert residual[5] == "1" and residual[beyond_header.index("constant (baseline) ∂q̈/∂τ error")] == "1"


def test_results_csv_has_excitation_prior_error_and_the_control_metrics(sweep, tmp_path):
    out = tmp_path / "report"
    report([_control_sweep(tmp_path / "control")], out)
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert len(rows) == sum(map(len, CONTROL.values())) + 6  # a run shown beside another prior is one row
    by = {(r["model"], r["excitation"], r["prior_error"], r["scenario"], r["seed"]): r for r in rows}
    dithered = by[("ffnn", "dither", "", "flat", "1")]
    assert float(dithered["nmse_pooled"]) == 0.22 and float(dithered["tau_jacobian_error"]) == 0.5
    assert float(dithered["tip_acc_rms"]) == 1.3 and float(dithered["tip_acc_normal_rms"]) == 0.65
    assert float(dithered["off_path_nmse"]) == pytest.approx(2.2)
    assert float(by[("residual", "none", "0.1", "flat", "2")]["nmse_pooled"]) == 0.022
    assert float(by[("rigid_body", "none", "0.0", "flat", "0")]["tau_jacobian_error"]) == 0.0
    old = by[("ffnn", "none", "", "incline", "0")]  # written before excitation and the control metrics
    assert [old[k] for k in ("nmse_pooled", "tip_acc_rms", "tau_jacobian_error", "off_path_nmse")] == [""] * 4
    assert float(old["nmse"]) == NMSE[("incline", "ffnn")][0]
    # today's sweeps: the new columns are there, empty, and the report reads as before (no new column)
    text = report([sweep], tmp_path / "old").read_text()
    assert "nMSE pooled" not in text and "∂q̈/∂τ error" not in text
    header = next(csv.reader((tmp_path / "old" / "results.csv").open()))
    assert header[9:19] == [
        "excitation",
        "prior_error",
        "nmse_pooled",
        "tip_acc_rms",
        "tip_acc_normal_rms",
        "tau_jacobian_error",
        "tau_jacobian_error_contact",
        "off_path_nmse",
        "nmse",
        "mse_phys",
    ]
    assert {r["excitation"] for r in csv.DictReader((tmp_path / "old" / "results.csv").open())} == {"none"}


# Rolled-out test trajectories per run, (model, excitation, prior_error) -> per seed [(tip tracking RMS mm,
# max penetration mm, MuJoCo's max penetration mm, diverged)]; tracking None: the state blew up.
LOOP = {
    ("constant", "none", None): [[(800.0, 9.0, 0.01, True), (None, 12.0, 0.02, True), (700.0, 7.0, 0.01, True)]],
    ("rigid_body", "none", 0.0): [[(1.5, 1.40, 0.01, False), (1.7, 1.45, 0.02, False), (1.6, 1.42, 0.00, False)]],
    ("rigid_body", "none", 0.1): [[(3.0, 1.9, 0.01, False), (3.4, 2.1, 0.02, False), (2.9, 2.0, 0.00, False)]],
    ("ffnn", "none", None): [
        [(600.0, 3.0, 0.01, True), (None, 5.0, 0.02, True), (520.0, 2.0, 0.01, True)],
        [(700.0, 4.0, 0.01, True), (650.0, 3.5, 0.02, True), (610.0, 2.5, 0.00, False)],
        [(None, 6.0, 0.01, True), (None, 6.5, 0.02, True), (580.0, 1.0, 0.01, True)],
    ],
    ("residual", "none", 0.1): [
        [(0.9, 0.05, 0.01, False), (1.1, 0.07, 0.02, False), (1.0, 0.06, 0.00, False)],
        [(0.8, 0.04, 0.01, False), (1.3, 0.09, 0.02, False), (1.2, 0.05, 0.01, False)],
        [(1.0, 0.06, 0.01, False), (0.7, 0.03, 0.02, False), (9.0, 0.30, 0.00, True)],
    ],
}


def _write_loop_rollouts(root: pathlib.Path) -> None:
    for (model, excitation, prior), per_seed in LOOP.items():
        for seed, trajectories in enumerate(per_seed):
            job = root / f"{excitation}_{prior}" / "flat" / model / "constant_50" / f"seed{seed}"
            write_rollouts(job, {"diverged_fraction": float(np.mean([t[3] for t in trajectories]))})
            rollouts = json.loads((job / ROLLOUTS_FILE).read_text())
            rollouts["per_env"]["flat_horizontal"]["trajectories"] = [
                {"index": i, "tracking_rms_mm": rms, "penetration_max_mm": pen,
                 "reference_penetration_max_mm": ref, "diverged": diverged}
                for i, (rms, pen, ref, diverged) in enumerate(trajectories)
            ]  # fmt: skip
            (job / ROLLOUTS_FILE).write_text(json.dumps(rollouts))


def _loop_medians(key: tuple, index) -> list[float]:
    """Per seed: the median over its trajectories of one column (index into LOOP's tuples, or "excess")."""
    out = []
    for trajectories in LOOP[key]:
        if index == "excess":
            values = [t[1] - t[2] for t in trajectories]
        else:
            values = [t[index] for t in trajectories if t[index] is not None]
        out.append(float(np.median(values)))
    return out


def test_the_closed_loop_map_has_every_model_per_condition_with_mujocos_penetration(tmp_path):
    root = _control_sweep(tmp_path / "control")
    _write_loop_rollouts(root)
    out = tmp_path / "report"
    text = report([root], out).read_text()
    section = _section(text, "Closed-loop map")
    header = _cells(section, "| regime |")
    assert header == [
        "regime",
        "Environment",
        "Model",
        "seeds",
        "diverged fraction",
        "median tip RMS (mm)",
        "median max penetration (mm)",
        "median max penetration, MuJoCo (mm)",
        "median excess over MuJoCo (mm)",
    ]
    rows = [_cells(line, "|") for line in section.splitlines() if line.startswith("| `smooth")]
    assert [(r[0], r[2]) for r in rows] == [
        ("`smooth`", "constant (baseline)"),
        ("`smooth`", "rigid_body (baseline)"),
        ("`smooth`", "FFNN"),
        ("`smooth, prior error 0.1`", "constant (baseline)"),  # no prior: the same run beside every error
        ("`smooth, prior error 0.1`", "rigid_body (baseline)"),
        ("`smooth, prior error 0.1`", "FFNN"),
        ("`smooth, prior error 0.1`", "residual"),
    ]
    by = {(r[0], r[2]): r for r in rows}
    rigid = by[("`smooth`", "rigid_body (baseline)")]
    # one run: medians of its three trajectories (excess: of 1.39, 1.43, 1.42)
    assert rigid[3:] == ["1", "0", "1.6", "1.42", "0.01", "1.42"]
    assert by[("`smooth, prior error 0.1`", "rigid_body (baseline)")][5:7] == ["3", "2"]
    assert by[("`smooth`", "FFNN")][3:] == by[("`smooth, prior error 0.1`", "FFNN")][3:]
    for label, key in (("`smooth`", ("ffnn", "none", None)), ("`smooth, prior error 0.1`", ("residual", "none", 0.1))):
        row = by[(label, "FFNN" if key[0] == "ffnn" else "residual")]
        assert row[3] == "3"
        diverged = [float(np.mean([t[3] for t in ts])) for ts in LOOP[key]]
        for column, values in (
            (4, diverged),
            (5, _loop_medians(key, 0)),  # over the trajectories that did not blow up
            (6, _loop_medians(key, 1)),
            (7, _loop_medians(key, 2)),
            (8, _loop_medians(key, "excess")),
        ):
            _assert_estimate(row[column], np.mean(values), _three_seed_ci(values))
    # one heat map per section key: its scenarios are its rows, (1.2 + 0.8 rows) inches tall at the report's dpi
    for label, figure in (
        ("smooth", "closed_loop_map_smooth.png"),
        ("smooth, prior error 0.1", "closed_loop_map_smooth_prior0.1.png"),
    ):
        assert f"![closed-loop map, {label}]({figure})" in section
        png = (out / figure).read_bytes()
        assert png[:4] == b"\x89PNG"
        scenarios = {r[1] for r in rows if r[0] == f"`{label}`"}
        assert int.from_bytes(png[20:24], "big") == round((1.2 + 0.8 * len(scenarios)) * DPI)
    assert not (out / "closed_loop_map.png").exists()
