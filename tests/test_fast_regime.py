"""The `fast` regime (conf/regime/fast.yaml, 1 s circles) does what it is meant to (issue 24, item 4).

Meant: the tip is in contact for as much of each circle as in `smooth` (the 45° plane: >= 0.4 of the
samples; smooth has 0.485) and the controller does not saturate (<= 1 % of the samples), so the data
show fast motion through contact, not an arm that has lost its path.

On the 45° plane this does not hold today, and no setting of the regime alone makes it hold
(docs/data.md "Contact regimes" says why): the desired path's corners where the circle meets the
surface (pgnn.sim.circles.desired_tip_path clamps it to the press depth) and a wrist that traces the
circle at its singularity (joints 5 and 7 within 8° of collinear, joint 5 swinging 1.3 rad per
circle) ask joint 5 for more than its 12 N m at 1 s per circle. The incline test is therefore an
expected failure, strict: once the path and posture are fixed it passes, and strict makes that an
error until the mark is removed.
"""

from __future__ import annotations

import pytest
from helpers.configs import compose_generate

from pgnn.data import load_dataset

# The thresholds: the contact fraction of smooth's 45° plane (0.485 measured, docs/data.md)
# rounded down, and at most 1 % of the samples with a clipped torque.
MIN_CONTACT_FRACTION = 0.4
MAX_SATURATION_FRACTION = 0.01
# A few trajectories: the incline's radii cycle through 4 values, so 4 trajectories hold each once.
SMALL = ("regime=fast", "env.n_trajectories=4")


def _fast(data_root, env: str):
    cfg = compose_generate(f"env={env}", *SMALL).env
    assert cfg.period_s == 1.0  # fast is 1 s circles: 100 samples per circle at 100 Hz
    return load_dataset(cfg, data_dir=data_root)


def _saturation(meta) -> float:
    """Fraction of samples whose torque was clipped: every trajectory has as many samples."""
    rows = meta["trajectories"]
    return sum(row["torque_saturation_fraction"] for row in rows) / len(rows)


@pytest.mark.slow  # 68.6 s here (4 one-second circles at 1 kHz, 3 s settling each; shared machine, load ~8)
@pytest.mark.xfail(
    strict=True,
    reason="joint 5 saturates on the 45° plane at 1 s circles (corners of the clamped path, wrist singularity); "
    "the fix is outside conf/regime/fast.yaml (docs/data.md 'Contact regimes')",
)
def test_fast_on_the_45_degree_plane_stays_in_contact_without_saturating(data_root):
    meta = _fast(data_root, "incline_horizontal").meta
    assert meta["contact_fraction"] >= MIN_CONTACT_FRACTION
    assert _saturation(meta) <= MAX_SATURATION_FRACTION


@pytest.mark.slow  # 22.8 s here (same machine)
def test_fast_on_the_flat_plane_stays_in_contact_without_saturating(data_root):
    meta = _fast(data_root, "flat_horizontal").meta
    assert meta["contact_fraction"] == 1.0  # pressed onto the plane for the whole circle, as in smooth
    assert _saturation(meta) <= MAX_SATURATION_FRACTION
