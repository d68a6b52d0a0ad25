"""The report's data-efficiency section with the models on the prior: every learned model paired with FFNN per
size on nMSE pooled, and each model's closed-loop outcome per size, against values worked out here."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from helpers.result_files import write_job, write_rollouts

from pgnn.report import report
from pgnn.results import RESULTS_FILE

# (model, N) -> nMSE pooled per seed, smooth, flat plane; N = 54 (43 + 11) is the full data. residual is lower than
# FFNN on every seed at N = 2 (6 pairs: Wilcoxon p = 2/64, resolved) and either way at N = 5.
POOLED = {
    ("ffnn", 2): [0.9, 1.1, 1.0, 0.95, 1.05, 1.0],
    ("residual", 2): [0.3, 0.4, 0.35, 0.2, 0.45, 0.3],
    ("ffnn", 5): [0.6, 0.7, 0.65, 0.62, 0.68, 0.66],
    ("residual", 5): [0.61, 0.69, 0.66, 0.6, 0.7, 0.64],
    ("ffnn", 54): [0.1, 0.12, 0.11, 0.1, 0.13, 0.1],
    ("residual", 54): [0.01, 0.012, 0.011, 0.01, 0.013, 0.01],
    ("constant", 54): [1.0],
}
DIVERGED = {("ffnn", 2): [1.0, 1.0, 0.5, 1.0, 1.0, 1.0], ("residual", 2): [0.0, 0.5, 0.0, 0.0, 0.0, 0.0]}  # N = 2 only


@pytest.fixture(scope="module")
def section(tmp_path_factory) -> str:
    root = tmp_path_factory.mktemp("efficiency") / "sweep"
    for (model, n), values in POOLED.items():
        for seed, pooled in enumerate(values):
            test = {"nmse": 1e3 * pooled, "nmse_pooled": pooled, "mse": pooled, "violation_rate": 0.1}
            job = write_job(root / f"n{n}", "flat", model, seed, test)
            results = json.loads((job / RESULTS_FILE).read_text())
            val = max(round(0.2 * n), 1)
            results |= {"n_trajectories": {"train": n - val, "val": val, "test": 6}, "excitation": "none"}
            results["prior_error"] = 0.0 if model == "residual" else None
            results["penalty"]["used"] = False
            if n != 54:
                results["train_trajectories"] = n
            if model == "constant":
                results["baseline"] = "constant"
            (job / RESULTS_FILE).write_text(json.dumps(results))
            if (model, n) in DIVERGED:
                mean = {"diverged_fraction": DIVERGED[(model, n)][seed], "tracking_rms_mm": 10.0 * (seed + 1)}
                write_rollouts(job, mean)
    text = report([root], tmp_path_factory.mktemp("out")).read_text()
    return text.split("## Data efficiency", 1)[1].split("\n## ", 1)[0]


def _table(section: str, first_header: str) -> tuple[list[str], dict[str, list[str]]]:
    """The header and rows (by N) of the table whose header starts with ``first_header``."""
    lines = section.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(first_header))
    cells = [[c.strip() for c in line.strip().strip("|").split("|")] for line in lines[start:]]
    rows = {}
    for row in cells[2:]:
        if len(row) < 2 or not row[0].isdigit():
            break
        rows[row[0]] = row
    return cells[0], rows


def test_every_learned_model_is_paired_with_ffnn_per_size_on_nmse_pooled(section):
    header, rows = _table(section, "| N | seeds |")
    assert header[2:5] == ["constant (baseline) nMSE pooled", "FFNN nMSE pooled", "residual nMSE pooled"]
    ratio_column = header.index("FFNN / residual (nMSE pooled)")
    assert header[ratio_column + 1] == "verdict (residual)"
    assert list(rows) == ["2", "5", "54"]
    for n in ("2", "5", "54"):
        logs = np.log(POOLED[("ffnn", int(n))]) - np.log(POOLED[("residual", int(n))])
        shown = float(rows[n][ratio_column].split(" ")[0])
        assert shown == pytest.approx(math.exp(logs.mean()), rel=5e-3)  # 3 significant digits
        column = header.index("residual nMSE pooled")
        assert float(rows[n][column].split(" ")[0]) == pytest.approx(np.mean(POOLED[("residual", int(n))]), rel=5e-4)
    assert rows["2"][ratio_column + 1] == "residual lower"
    assert rows["5"][ratio_column + 1] == "not resolved"
    assert rows["54"][2] == "1" and rows["2"][2] == "—"  # the constant predictor: its full-data run alone
    assert (
        "Of the 2 FFNN / residual comparisons below the full data, residual is lower in 1 and FFNN in 0, where about "
        "0.1 would be resolved by chance alone." in section
    )


def test_the_closed_loop_outcome_per_size_is_beside_it(section):
    header, rows = _table(section, "| N | FFNN diverged fraction |")
    assert header == ["N", "FFNN diverged fraction", "residual diverged fraction", "FFNN tip tracking RMS (mm)",
                      "residual tip tracking RMS (mm)"]  # fmt: skip
    for column, model in ((1, "ffnn"), (2, "residual")):
        assert float(rows["2"][column].split(" ")[0]) == pytest.approx(np.mean(DIVERGED[(model, 2)]), rel=5e-3)
    assert float(rows["2"][3].split(" ")[0]) == pytest.approx(35.0, rel=5e-4)  # mean of 10, 20, ..., 60
    assert rows["5"][1:] == ["—"] * 4  # not rolled out
