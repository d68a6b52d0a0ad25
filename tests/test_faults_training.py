"""Killed training runs and sweeps lose nothing; bad checkpoints fail naming the file."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from helpers.configs import TINY_ENV, UNCOMPILED, compose_train, run
from helpers.files import snapshot
from helpers.paths import REPO
from helpers.processes import HANG_GUARD_S, wait_for

from pgnn.data.dataset import load_dataset
from pgnn.errors import CheckpointError
from pgnn.modules.dynamics_module import DynamicsModule

# 20 five-second circles: ~7,000 training samples, a few hundred optimiser steps an epoch
LONGER_ENV = ["scenario.envs.flat_horizontal.n_trajectories=20", "scenario.envs.flat_horizontal.period_s=5"]


def _train_cmd(data_dir, *args: str, multirun: bool = False) -> list[str]:
    flags = ["-m"] if multirun else []  # Hydra wants its flags before the overrides
    return [sys.executable, "-m", "pgnn.train", *flags, f"paths.data_dir={data_dir}", UNCOMPILED, *args]


def test_run_killed_mid_epoch_resumes_and_ends_like_an_uninterrupted_run(tmp_path, data_dir):
    args = [*LONGER_ENV, "trainer.max_epochs=4", "data.steps_per_block=4", "seed=3"]
    # the data, made here (in this process) before the run that is killed
    load_dataset(compose_train(*LONGER_ENV).scenario.envs.flat_horizontal, data_dir=data_dir)
    run_dir = tmp_path / "killed"
    victim = subprocess.Popen(
        _train_cmd(data_dir, *args, f"hydra.run.dir={run_dir}"),
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    last = run_dir / "checkpoints" / "last.ckpt"
    wait_for(last.exists, what=f"{last} to appear", running=victim, step=0.02)  # epoch 0 is done; epoch 1 is running
    time.sleep(0.2)
    victim.send_signal(signal.SIGKILL)
    victim.wait()
    assert not (run_dir / "results.json").exists()

    again = subprocess.run(
        _train_cmd(data_dir, *args, f"hydra.run.dir={run_dir}"), cwd=REPO, capture_output=True, text=True
    )
    assert again.returncode == 0, again.stderr[-3000:]
    resumed = json.loads((run_dir / "results.json").read_text())
    assert resumed["resumed_from"] == str(last)

    straight = subprocess.run(
        _train_cmd(data_dir, *args, f"hydra.run.dir={tmp_path / 'straight'}"), cwd=REPO, capture_output=True, text=True
    )
    assert straight.returncode == 0, straight.stderr[-3000:]
    reference = json.loads((tmp_path / "straight" / "results.json").read_text())
    assert resumed["test"] == reference["test"]
    assert resumed["best_epoch"] == reference["best_epoch"] and resumed["epochs_run"] == reference["epochs_run"]


@pytest.mark.slow  # a real multirun, killed and run again
def test_sweep_killed_halfway_reruns_only_unfinished_jobs(tmp_path, data_dir):
    sweep = tmp_path / "sweep"
    cmd = _train_cmd(
        data_dir, "seed=0,1,2", *TINY_ENV, "trainer.max_epochs=2", f"hydra.sweep.dir={sweep}", multirun=True
    )
    victim = subprocess.Popen(
        cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    wait_for(lambda: list(sweep.glob("**/results.json")), what="a first finished job", running=victim, step=0.02)
    os.killpg(victim.pid, signal.SIGKILL)
    victim.wait()
    finished = {p: p.stat().st_mtime_ns for p in sweep.glob("**/results.json")}
    assert 1 <= len(finished) < 3

    again = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    assert again.returncode == 0, again.stderr[-3000:]
    assert (again.stdout + again.stderr).count("already finished with this config") == len(finished)
    results = sorted(sweep.glob("**/results.json"))
    assert sorted(json.loads(p.read_text())["seed"] for p in results) == [0, 1, 2]
    for path, mtime in finished.items():
        assert path.stat().st_mtime_ns == mtime  # finished jobs were not re-run


def test_changed_config_in_the_same_directory_is_not_skipped(tmp_path, data_dir):
    first, _ = run(tmp_path, data_dir, "trainer.max_epochs=1")
    again, _ = run(tmp_path, data_dir, "trainer.max_epochs=1")
    assert again == first  # skipped: same config, same directory
    changed, _ = run(tmp_path, data_dir, "trainer.max_epochs=1", "model.optimizer.lr=0.01")
    assert changed["config_hash"] != first["config_hash"]


@pytest.mark.parametrize("damage", ["truncate", "garbage", "empty"])
def test_corrupt_checkpoint_names_the_file(tmp_path, data_dir, damage):
    run(tmp_path / "ok", data_dir, "trainer.max_epochs=1")
    good = tmp_path / "ok" / "checkpoints" / "last.ckpt"
    bad = tmp_path / f"{damage}.ckpt"
    content = {"truncate": good.read_bytes()[: good.stat().st_size // 3], "garbage": b"not a checkpoint", "empty": b""}
    bad.write_bytes(content[damage])
    with pytest.raises(CheckpointError, match=rf"checkpoint '{bad}' cannot be read"):
        run(tmp_path / "resumed", data_dir, f"resume={bad}")
    assert not (tmp_path / "resumed" / "results.json").exists()
    with pytest.raises(CheckpointError, match=str(bad)):
        DynamicsModule.load(str(bad))


def test_a_rerun_while_the_job_is_locked_leaves_its_files_alone(tmp_path, data_dir):
    from pgnn import locks

    run_dir = tmp_path / "job"
    args = [*TINY_ENV, "trainer.max_epochs=2", f"hydra.run.dir={run_dir}"]
    subprocess.run(_train_cmd(data_dir, *args), cwd=REPO, check=True, capture_output=True)
    (run_dir / "results.json").unlink()  # as a killed job leaves it: attempt.json and last.ckpt, no results
    with locks.exclusive(run_dir / "train.lock"):  # this test process is "the process training the job"
        before = snapshot(run_dir)
        again = subprocess.run(
            _train_cmd(data_dir, *args), cwd=REPO, capture_output=True, text=True, timeout=HANG_GUARD_S
        )
        after = snapshot(run_dir)
    assert again.returncode == 0, again.stderr[-3000:]
    assert f"another process is training this job (pid {os.getpid()}" in again.stdout + again.stderr
    hydra_own = {"train.log"} | {name for name in after if name.startswith(".hydra/")}  # written before pgnn runs
    assert {k: v for k, v in after.items() if k not in hydra_own} == {
        k: v for k, v in before.items() if k not in hydra_own
    }
    assert not (run_dir / "results.json").exists()

    resumed = subprocess.run(
        _train_cmd(data_dir, *args), cwd=REPO, capture_output=True, text=True, timeout=HANG_GUARD_S
    )
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert json.loads((run_dir / "results.json").read_text())["resumed_from"] == str(
        run_dir / "checkpoints" / "last.ckpt"
    )


def test_train_log_holds_the_run_summary_data_epochs_and_result(tmp_path, data_dir):
    run_dir = tmp_path / "run"
    done = subprocess.run(
        _train_cmd(data_dir, *TINY_ENV, "trainer.max_epochs=3", f"hydra.run.dir={run_dir}"),
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=HANG_GUARD_S,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    results = json.loads((run_dir / "results.json").read_text())
    log = (run_dir / "train.log").read_text()
    assert "run: scenario flat (train flat_horizontal, test flat_horizontal), model pgnn" in log
    assert f"data: flat_horizontal ({sum(results['n_samples'].values())} samples)" in log
    epoch_lines = [line for line in log.splitlines() if "] - epoch " in line]
    assert len(epoch_lines) == results["epochs_run"] == 3
    assert "epoch 1/3" in epoch_lines[0] and "val mse" in epoch_lines[0] and "remaining: at most" in epoch_lines[0]
    assert "`Trainer.fit` stopped: `max_epochs=3` reached" in log  # Lightning's own lines reach train.log too
    assert f"test mse {results['test']['mse']:.4g}" in log
