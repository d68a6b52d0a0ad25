"""The report's closed-loop comparisons: pairs of models rolled out on the same trajectories, paired by seed, against
differences, ratios, intervals and rank tests worked out here with numpy and by listing every sign flip."""

from __future__ import annotations

import itertools
import json
import math
import re

import numpy as np
import pytest
from helpers.result_files import write_job, write_rollouts
from helpers.statistics import brute_force_wilcoxon

from pgnn.report import report
from pgnn.reporting import statistics as stats
from pgnn.results import RESULTS_FILE, ROLLOUTS_FILE

SEEDS = range(6)


def _trajectories(seed: int, rms: float, penetration: float, diverged: int) -> list[tuple]:
    """Three trajectories of one run: (tip RMS mm or None, max penetration mm, diverged); the first ``diverged``
    of them diverged (and, for a diverged one of an odd seed, blew up: no RMS)."""
    out = []
    for i in range(3):
        gone = i < diverged
        tracking = None if gone and seed % 2 else rms * (1 + 0.1 * i) * (10 if gone else 1)
        out.append((tracking, penetration + 0.01 * i, gone))
    return out


# (model, prior error) -> per seed its trajectories; on the flat plane, regime smooth.
# - PGNN diverges on one trajectory fewer than FFNN on every seed (6 pairs of -1/3: p = 2/64, resolved);
# - residual at ε = 0 diverges on none; residual_pgnn's penetration is above and below residual's (mixed signs);
# - residual at ε = 0.1 tracks worse than at ε = 0 on every seed; residual_wall penetrates less on every seed;
# - FFNN's odd seeds have a blown-up trajectory: their RMS median is over the others.
LOOP = {
    ("constant", None): [_trajectories(0, 500.0, 9.0, 3)],
    ("ffnn", None): [_trajectories(s, 40.0 + s, 3.0 + 0.2 * s, 2 + (s % 2)) for s in SEEDS],
    ("pgnn", None): [_trajectories(s, 42.0 - s, 2.0 + 0.3 * s, 1 + (s % 2)) for s in SEEDS],
    ("residual", 0.0): [_trajectories(s, 1.0 + 0.1 * s, 0.5 + 0.05 * s, 0) for s in SEEDS],
    ("residual_pgnn", 0.0): [_trajectories(s, 1.1 + 0.1 * s, 0.5 + 0.05 * s + (-0.1) ** s, 0) for s in SEEDS],
    ("residual_wall", 0.0): [_trajectories(s, 1.0 + 0.1 * s, 0.1 + 0.01 * s, 0) for s in SEEDS],
    ("residual", 0.1): [_trajectories(s, 2.0 + 0.3 * s, 0.6 + 0.05 * s, 0) for s in SEEDS],
}


@pytest.fixture(scope="module")
def section(tmp_path_factory) -> str:
    root = tmp_path_factory.mktemp("pairs") / "sweep"
    for (model, prior), per_seed in LOOP.items():
        for seed, trajectories in enumerate(per_seed):
            job = write_job(root / f"{model}_{prior}", "flat", model, seed, {"nmse": 1.0, "mse": 1.0})
            results = json.loads((job / RESULTS_FILE).read_text())
            results.update(excitation="none", prior_error=prior)
            results["penalty"]["used"] = model in ("pgnn", "residual_pgnn")
            if model == "constant":
                results["baseline"] = model
            (job / RESULTS_FILE).write_text(json.dumps(results))
            write_rollouts(job, {"diverged_fraction": float(np.mean([t[2] for t in trajectories]))})
            rollouts = json.loads((job / ROLLOUTS_FILE).read_text())
            rollouts["per_env"]["flat_horizontal"]["trajectories"] = [
                {"index": i, "tracking_rms_mm": rms, "penetration_max_mm": pen, "diverged": gone}
                for i, (rms, pen, gone) in enumerate(trajectories)
            ]
            (job / ROLLOUTS_FILE).write_text(json.dumps(rollouts))
    text = report([root], tmp_path_factory.mktemp("out")).read_text()
    return text.split("## Closed-loop comparisons", 1)[1].split("\n## ", 1)[0]


def _rows(section: str) -> dict[tuple[str, str], list[str]]:
    rows = [line.strip().strip("|").split("|") for line in section.splitlines() if line.startswith("| `")]
    return {(r[0].strip(), r[2].strip()): [c.strip() for c in r] for r in rows}


def _per_seed(arm: tuple, column: int) -> dict[int, float]:
    """Per seed: the diverged fraction (column 2) or the median over trajectories of RMS (0) or penetration (1);
    a seed where no trajectory has the value (every one blew up) has none."""
    out = {}
    for seed, trajectories in enumerate(LOOP[arm]):
        values = [t[column] for t in trajectories if t[column] is not None]
        if values:
            out[seed] = float(np.mean(values)) if column == 2 else float(np.median(values))
    return out


def _exact_bootstrap_ci(values: np.ndarray) -> tuple[float, float]:
    """The ideal percentile bootstrap CI of the mean: quantiles of the distribution of all n^n equally likely
    resamples (its inverse CDF, which many resamples approach; with 3 values: their range)."""
    resamples = np.array(list(itertools.product(range(values.size), repeat=values.size)))
    return tuple(np.quantile(values[resamples].mean(axis=1), [0.025, 0.975], method="inverted_cdf"))


def _assert_paired(cell: str, values: np.ndarray, *, ratio: bool) -> None:
    """``cell`` shows mean(values) (exp of it for a ratio of logs) [CI] (pairs), Wilcoxon p."""
    match = re.search(r"(-?[\d.e+-]+)(?: \[(\S+), (\S+)\])? \((\d+)\), p = ([\d.e+-]+)", cell)
    assert match, cell
    shown, low, high, pairs, p = match.groups()
    assert int(pairs) == values.size
    back = math.exp if ratio else float
    assert float(shown) == pytest.approx(back(values.mean()), rel=5e-3, abs=1e-12)  # 3 significant digits
    ci = [back(v) for v in _exact_bootstrap_ci(values)]
    width = ci[1] - ci[0]
    for bound, exact in ((low, ci[0]), (high, ci[1])):  # the report's 10,000 resamples carry a Monte Carlo error
        assert float(bound) == pytest.approx(exact, rel=5e-3, abs=0.03 * width + 1e-12)
    assert float(p) == pytest.approx(brute_force_wilcoxon(list(values)), rel=0.03)  # 2 significant digits


def test_the_comparisons_pair_the_penalty_the_structure_the_wall_and_the_prior_error_once_each(section):
    header = [c.strip() for c in next(ln for ln in section.splitlines() if ln.startswith("| regime")).split("|")[1:-1]]
    assert header[:4] == ["regime", "Environment", "reference → model", "asks"]
    assert header[4:] == ["Δ diverged fraction (model − reference)", "reference / model, median tip RMS",
                          "Δ median max penetration, mm (model − reference)"]  # fmt: skip
    assert [(key, pair, row[3]) for (key, pair), row in _rows(section).items()] == [
        ("`smooth`", "FFNN → PGNN", "penalty"),
        ("`smooth`", "FFNN → residual", "structure"),
        ("`smooth`", "residual → residual_pgnn", "penalty"),
        ("`smooth`", "residual → residual_wall", "wall"),
        ("`smooth, prior error 0.1`", "FFNN → residual", "structure"),  # FFNN → PGNN is not repeated here
        ("`smooth, prior error 0.1`", "residual (prior error 0) → residual", "prior error"),
    ]  # the constant baseline is no arm of any pair


@pytest.mark.parametrize(
    ("key", "pair", "reference", "model"),
    [
        ("`smooth`", "FFNN → PGNN", ("ffnn", None), ("pgnn", None)),
        ("`smooth`", "residual → residual_pgnn", ("residual", 0.0), ("residual_pgnn", 0.0)),
        ("`smooth, prior error 0.1`", "residual (prior error 0) → residual", ("residual", 0.0), ("residual", 0.1)),
        ("`smooth, prior error 0.1`", "FFNN → residual", ("ffnn", None), ("residual", 0.1)),
    ],
)
def test_each_comparison_is_the_paired_difference_or_ratio_over_the_seeds_both_arms_have(
    section, key, pair, reference, model
):
    row = _rows(section)[(key, pair)]
    for column, index in ((4, 2), (6, 1)):  # differences: diverged fraction, median penetration
        theirs, mine = _per_seed(reference, index), _per_seed(model, index)
        _assert_paired(row[column], np.array([mine[s] - theirs[s] for s in SEEDS]), ratio=False)
    theirs, mine = _per_seed(reference, 0), _per_seed(model, 0)
    both = sorted(set(theirs) & set(mine))  # FFNN's odd seeds blew up on every trajectory: no RMS to pair
    assert len(both) == (3 if reference[0] == "ffnn" else 6)
    logs = np.log([theirs[s] for s in both]) - np.log([mine[s] for s in both])
    _assert_paired(row[5], logs, ratio=True)


def test_a_resolved_comparison_names_the_lower_arm_and_a_mixed_one_is_not_bold(section):
    rows = _rows(section)
    assert rows[("`smooth`", "FFNN → PGNN")][4].endswith("PGNN lower**")  # one trajectory fewer on every seed
    assert not rows[("`smooth`", "residual → residual_pgnn")][6].startswith("**")  # mixed signs
    assert rows[("`smooth`", "residual → residual_wall")][6].endswith("residual_wall lower**")
    assert rows[("`smooth`", "residual → residual_wall")][4] == "0 [0, 0] (6), p = 1"  # neither diverges
    prior = rows[("`smooth, prior error 0.1`", "residual (prior error 0) → residual")]
    assert prior[5].endswith("residual (prior error 0) lower**")  # the exact prior tracks closer on every seed
    count = next(line for line in section.splitlines() if "comparisons are resolved" in line)
    assert f"where about {stats.ALPHA * 18:.1f} would be by chance alone." in count  # 6 pairs x 3 metrics
    # fewer diverged on every seed: PGNN than FFNN, residual than FFNN at both errors; no other pair diverges
    assert "(diverged fraction 3, 3 of them with the model lower; tip RMS" in count
    assert "; 0 after Holm's adjustment)" in count  # 6 pairs give p >= 2/64, and 18 x 2/64 > 0.05
    assert count.endswith("‡ is out of reach at this size.")


def test_a_paired_difference_is_the_mean_with_its_interval_and_signed_rank_test():
    d = stats.mean_difference([1.0, 2.0, 3.5], [0.0, 0.0, 0.5])
    assert (d.difference, d.n) == (2.0, 3) and d.p_value == 0.25  # three positive of three: 2/8
    assert d.ci is not None and 1.0 <= d.ci.low <= d.ci.high <= 3.0
    assert not stats.is_resolved(d)  # 3 pairs cannot reach p < 0.05
    six = stats.mean_difference([0.0] * 6, [0.5, 1.0, 0.5, 1.0, 0.5, 1.0])
    assert six.difference == -0.75 and six.p_value == pytest.approx(2 / 64) and stats.is_resolved(six)
    assert stats.mean_difference([], []) == stats.PairedDifference(None, None, None, 0)
    with pytest.raises(ValueError, match="equal length"):
        stats.mean_difference([1.0], [1.0, 2.0])
    with pytest.raises(ValueError, match="finite"):
        stats.mean_difference([float("nan")], [1.0])
