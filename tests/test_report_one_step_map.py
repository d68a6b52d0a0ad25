"""The report's one-step map and control-authority sections: every learned model against FFNN on the headline
one-step metrics, per condition, against ratios, intervals and rank tests worked out here with numpy."""

from __future__ import annotations

import itertools
import json
import math
import re

import numpy as np
import pytest
from helpers.result_files import write_job
from helpers.statistics import brute_force_wilcoxon

from pgnn.report import report
from pgnn.results import RESULTS_FILE

SEEDS = range(6)
# (model, prior error, λ schedule) -> per seed (nmse_pooled, tip_acc_rms, tau_jacobian_error), flat plane, smooth.
# residual at ε = 0 beats FFNN's nMSE pooled on every seed (6 pairs: p = 2/64) and ties on the tip; PGNN is worse
# on every seed's tip; PGNN with another λ schedule (the ablation's) is not a condition of the map.
PAPER, OTHER = 50, 5  # constant λ: the paper's, and the ablation's other one
RUNS = {
    ("constant", None, PAPER): [(1.0, 9.0, 1.0)],
    ("rigid_body", 0.0, PAPER): [(0.05, 0.3, 0.04)],
    ("rigid_body", 0.1, PAPER): [(0.09, 0.6, 0.1)],
    ("ffnn", None, PAPER): [(0.30, 2.0, 1.8), (0.36, 2.6, 1.7), (0.33, 2.3, 1.9), (0.31, 2.1, 2.0),
                            (0.40, 2.2, 1.6), (0.29, 2.4, 1.75)],
    ("pgnn", None, PAPER): [(0.28, 2.9, 1.7), (0.40, 3.1, 1.8), (0.30, 2.6, 1.85), (0.35, 2.5, 1.9),
                            (0.31, 3.0, 1.5), (0.33, 2.7, 1.6)],
    ("pgnn", None, OTHER): [(0.01, 0.01, 0.01)] * 6,
    ("residual", 0.0, PAPER): [(0.010, 2.1, 0.02), (0.012, 2.5, 0.03), (0.011, 2.2, 0.025), (0.02, 2.0, 0.05),
                               (0.015, 2.3, 0.03), (0.013, 2.5, 0.02)],
    ("residual", 0.1, PAPER): [(0.020, 0.20, 0.10), (0.024, 0.25, 0.12), (0.022, 0.22, 0.11), (0.03, 0.3, 0.2),
                               (0.025, 0.21, 0.15), (0.021, 0.24, 0.13)],
}  # fmt: skip


@pytest.fixture(scope="module")
def text(tmp_path_factory) -> str:
    root = tmp_path_factory.mktemp("one_step") / "sweep"
    for (model, prior, lam), values in RUNS.items():
        schedule = {"name": "constant", "value": lam}
        for seed, (pooled, tip, jacobian) in enumerate(values):
            where = root / f"{model}_{prior}_{lam}"
            test = {"nmse": 1e3 * pooled, "nmse_pooled": pooled, "tip_acc_rms": tip, "mse": pooled}
            test |= {"tau_jacobian_error": jacobian, "off_path_nmse": 10 * pooled, "violation_rate": 0.1}
            job = write_job(where, "flat", model, seed, test, schedule)
            results = json.loads((job / RESULTS_FILE).read_text())
            results.update(excitation="none", prior_error=prior)
            results["penalty"]["used"] = model == "pgnn"
            if model in ("constant", "rigid_body"):
                results["baseline"] = model
            (job / RESULTS_FILE).write_text(json.dumps(results))
    return report([root], tmp_path_factory.mktemp("out")).read_text()


def _section(text: str, heading: str) -> str:
    return text.split(f"## {heading}", 1)[1].split("\n## ", 1)[0]


def _rows(section: str) -> dict[tuple[str, str], list[str]]:
    rows = [line.strip().strip("|").split("|") for line in section.splitlines() if line.startswith("| `")]
    return {(r[0].strip(), r[2].strip()): [c.strip() for c in r] for r in rows}


def _log_ratios(model: tuple, metric: int) -> np.ndarray:
    ffnn = [v[metric] for v in RUNS[("ffnn", None, PAPER)]]
    mine = [v[metric] for v in RUNS[model]]
    return np.log(ffnn) - np.log(mine)


def _exact_bootstrap_ci(values: np.ndarray) -> tuple[float, float]:
    """The ideal percentile bootstrap CI of the mean: quantiles over all n^n equally likely resamples."""
    resamples = np.array(list(itertools.product(range(values.size), repeat=values.size)))
    return tuple(np.quantile(values[resamples].mean(axis=1), [0.025, 0.975]))


def _half_unit(value: float, digits: int) -> float:
    """Half a unit in the last of ``digits`` significant digits of ``value``: the most rounding can move it."""
    return 0.5 * 10.0 ** (math.floor(math.log10(abs(value))) - digits + 1)


def _assert_ratio(cell: str, logs: np.ndarray) -> None:
    match = re.search(r"([\d.e+-]+) \[(\S+), (\S+)\] \((\d+)\), p = ([\d.e+-]+)", cell)
    assert match, cell
    ratio, low, high, pairs, p = (float(g) for g in match.groups()[:5])
    assert pairs == logs.size
    assert ratio == pytest.approx(math.exp(logs.mean()), rel=5e-3)  # 3 significant digits
    ci_low, ci_high = (math.exp(v) for v in _exact_bootstrap_ci(logs))
    width = ci_high - ci_low  # the report's 10,000 resamples carry a Monte Carlo error
    for shown, exact in ((low, ci_low), (high, ci_high)):  # bounds with 2 significant digits beside a 3-digit ratio
        assert abs(shown - exact) <= 0.03 * width + _half_unit(exact, 2)
    assert p == pytest.approx(brute_force_wilcoxon(list(logs)), rel=0.03)  # 2 significant digits


def test_the_one_step_map_pairs_every_learned_model_with_ffnn_on_the_headline_metrics(text):
    section = _section(text, "One-step map")
    header = [c.strip() for c in next(ln for ln in section.splitlines() if ln.startswith("| regime")).split("|")[1:-1]]
    assert header == ["regime", "Environment", "Model", "seeds", "nMSE pooled", "FFNN / model, nMSE pooled",
                      "tip acc. RMS (m/s²)", "FFNN / model, tip acc. RMS (m/s²)"]  # fmt: skip
    rows = _rows(section)
    assert list(rows) == [
        ("`smooth`", "constant (baseline)"),
        ("`smooth`", "rigid_body (baseline)"),
        ("`smooth`", "FFNN"),
        ("`smooth`", "PGNN"),  # the paper's schedule alone
        ("`smooth`", "residual"),
        ("`smooth, prior error 0.1`", "constant (baseline)"),  # the references, shown again
        ("`smooth, prior error 0.1`", "rigid_body (baseline)"),
        ("`smooth, prior error 0.1`", "FFNN"),
        ("`smooth, prior error 0.1`", "residual"),  # not PGNN again: it has no prior
    ]
    assert rows[("`smooth`", "rigid_body (baseline)")][4:6] == ["0.05", ""]
    assert rows[("`smooth, prior error 0.1`", "rigid_body (baseline)")][4:6] == ["0.09", ""]
    assert rows[("`smooth`", "FFNN")][5] == rows[("`smooth`", "FFNN")][7] == ""
    compared = (
        ("`smooth`", ("residual", 0.0, PAPER)),
        ("`smooth, prior error 0.1`", ("residual", 0.1, PAPER)),
        ("`smooth`", ("pgnn", None, PAPER)),
    )
    for label, model in compared:
        row = rows[(label, "PGNN" if model[0] == "pgnn" else "residual")]
        assert row[3] == "6"
        for column, metric in ((5, 0), (7, 1)):
            _assert_ratio(row[column], _log_ratios(model, metric))
    residual = rows[("`smooth`", "residual")]
    assert residual[5].startswith("**") and residual[5].endswith("residual**")  # better on every seed: p = 2/64
    assert not residual[7].startswith("**")  # the tip: mixed signs
    assert rows[("`smooth`", "PGNN")][7].endswith("FFNN**")  # PGNN's tip error is higher on every seed
    # resolved: residual's nMSE at both errors and its tip at 0.1, PGNN's tip (worse); with 6 pairs p >= 1/32,
    # and 6 x 1/32 > 0.05: nothing survives Holm's adjustment
    count = next(line for line in section.splitlines() if "comparisons are resolved" in line)
    assert count.startswith("4 of the 6 comparisons are resolved (3 with the model better than FFNN, 1 with FFNN")
    assert "0 after Holm's adjustment), where about 0.3 would be by chance alone" in count
    assert "‡ is out of reach at this size" in count


def test_the_closed_loop_and_one_step_maps_lead_the_papers_conditions_map(text):
    order = [line for line in text.splitlines() if line.startswith("## ")]
    headings = [h.split(":")[0] for h in order]
    assert (
        headings.index("## One-step map") < headings.index("## Control authority") < headings.index("## Conditions map")
    )


def test_control_authority_shows_each_models_torque_jacobian_error_beside_the_baselines(text):
    rows = _rows(_section(text, "Control authority"))
    assert rows[("`smooth`", "constant (baseline)")][4] == "1"  # ignores τ
    assert rows[("`smooth`", "rigid_body (baseline)")][4] == "0.04"
    values = [v[2] for v in RUNS[("residual", 0.1, PAPER)]]
    mean, low, high = (float(g) for g in re.fullmatch(r"(\S+) \[(\S+), (\S+)\]", rows[
        ("`smooth, prior error 0.1`", "residual")][4]).groups())  # fmt: skip
    assert mean == pytest.approx(np.mean(values), rel=5e-4)
    ci = _exact_bootstrap_ci(np.array(values))
    assert low == pytest.approx(ci[0], rel=5e-3, abs=0.03 * (ci[1] - ci[0]))
    assert high == pytest.approx(ci[1], rel=5e-3, abs=0.03 * (ci[1] - ci[0]))
    assert ("`smooth, prior error 0.1`", "PGNN") not in rows
