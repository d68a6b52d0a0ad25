"""Killed and concurrent generations never leave a dataset that reads as complete."""

from __future__ import annotations

import os
import pathlib
import signal
import subprocess
import sys
import time

import numpy as np
from helpers.configs import compose_generate
from helpers.paths import REPO
from helpers.processes import HANG_GUARD_S

from pgnn.data import dataset_dir, load_dataset
from pgnn.sim.rollout import SAMPLE_FIELDS

ARGS = ("env=flat_vertical", "env.n_trajectories=6")


def _start(data_dir: pathlib.Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "pgnn.generate", *ARGS, f"paths.data_dir={data_dir}"],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )


def _complete_datasets(root: pathlib.Path) -> list[pathlib.Path]:
    return [p for p in root.iterdir() if not p.name.startswith(".")] if root.exists() else []


def test_generation_killed_halfway_leaves_nothing_and_the_rerun_matches(tmp_path):
    victim = _start(tmp_path / "killed")
    seen = b""
    deadline = time.monotonic() + HANG_GUARD_S
    halfway = (b"2/6", b"3/6", b"4/6")  # trajectories done, as the progress bar reports them
    while not any(h in seen for h in halfway) and time.monotonic() < deadline:
        chunk = os.read(victim.stderr.fileno(), 4096)
        if not chunk:
            break
        seen += chunk
    assert any(h in seen for h in halfway), seen.decode(errors="replace")
    victim.send_signal(signal.SIGKILL)
    victim.wait()
    assert _complete_datasets(tmp_path / "killed") == []

    env = compose_generate(*ARGS).env
    resumed = load_dataset(env, data_dir=tmp_path / "killed")
    reference = load_dataset(env, data_dir=tmp_path / "reference")
    for key in SAMPLE_FIELDS:
        assert np.array_equal(resumed.arrays[key], reference.arrays[key]), key


def test_leftover_temporary_directory_is_never_read_and_gets_cleaned(tmp_path):
    env = compose_generate(*ARGS).env
    target = dataset_dir(env, tmp_path)
    stale = tmp_path / f".tmp-{target.name}-deadbeef"
    stale.mkdir(parents=True)
    (stale / "meta.json").write_text("{}")  # what a process killed while writing leaves behind
    dataset = load_dataset(env, data_dir=tmp_path)
    assert dataset.path == target
    assert not stale.exists()


def test_two_processes_asking_at_once_both_succeed_and_generate_once(tmp_path):
    first, second = _start(tmp_path), _start(tmp_path)
    outputs = [p.communicate(timeout=HANG_GUARD_S) for p in (first, second)]
    assert first.returncode == 0 and second.returncode == 0, outputs
    printed = {out.decode().strip().splitlines()[-1] for out, _ in outputs}
    assert len(printed) == 1
    assert _complete_datasets(tmp_path) == [pathlib.Path(printed.pop())]
    generated = [b"generating" in err for _, err in outputs]
    assert generated.count(True) == 1, "the dataset was generated more than once"
