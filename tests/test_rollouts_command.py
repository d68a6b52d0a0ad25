"""``python -m pgnn.rollouts``: closed-loop rollouts of real tiny runs, written beside their results.json.

Three runs of the tiny env (helpers.configs.TINY_ENV: 10 one-second trajectories, 1 test trajectory): a
2-epoch PGNN (a checkpoint), a 2-epoch ``model=projected`` (a checkpoint whose predictions need
J_c and M⁻¹J_cᵀu) and ``model=rigid_body`` (a baseline, nothing trained). Each gets
``.hydra/config.yaml`` as Hydra writes it for ``python -m pgnn.train``.
"""

from __future__ import annotations

import copy
import json
import math
import pathlib
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch
from helpers.configs import make_cfg
from helpers.paths import REPO
from helpers.processes import HANG_GUARD_S
from omegaconf import OmegaConf, open_dict

from pgnn import rollouts, training
from pgnn.modules import baselines
from pgnn.modules.dynamics_module import DynamicsModule
from pgnn.modules.losses import PROJECTION_MARGIN
from pgnn.modules.physical import PhysicalDynamics
from pgnn.modules.predictors import network_predictor
from pgnn.reporting import tables
from pgnn.run_dir import RunDir
from pgnn.sim import build_scene, harness
from pgnn.sim.evaluation import evaluate_model

ENV = "flat_horizontal"
RUNS = ("pgnn", "projected", "rigid_body")  # sorted, as the command lists them


def _train(out: pathlib.Path, data_dir: pathlib.Path, *overrides: str) -> dict:
    """A tiny run as ``python -m pgnn.train`` leaves it: results.json and the job's (unresolved) config."""
    cfg = make_cfg(out, data_dir, *overrides)
    results, _ = training.train(cfg)
    task = copy.deepcopy(cfg)
    with open_dict(task):
        del task["hydra"]  # Hydra saves the job's config without its own node, interpolations kept
    (out / ".hydra").mkdir(parents=True, exist_ok=True)
    OmegaConf.save(task, out / ".hydra" / "config.yaml")
    return results


@pytest.fixture(scope="module")
def sweep(tmp_path_factory, data_dir) -> pathlib.Path:
    root = tmp_path_factory.mktemp("rollouts") / "sweep"
    _train(root / "pgnn", data_dir, "seed=0")
    _train(root / "projected", data_dir, "model=projected", "seed=0")
    _train(root / "rigid_body", data_dir, "model=rigid_body")
    return root


@pytest.fixture(scope="module")
def rolled(sweep) -> subprocess.CompletedProcess:
    """``python -m pgnn.rollouts <sweep> --trajectories 1`` (one process: ``--workers 2`` costs ~10 s of imports)."""
    return subprocess.run(
        [sys.executable, "-m", "pgnn.rollouts", str(sweep), "--trajectories", "1"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=HANG_GUARD_S,
    )


def _numbers(obj):
    if isinstance(obj, dict):
        return [x for v in obj.values() for x in _numbers(v)]
    if isinstance(obj, list):
        return [x for v in obj for x in _numbers(v)]
    return [obj] if isinstance(obj, float | int) and not isinstance(obj, bool) else []


def test_every_run_gets_rollouts_json_with_finite_metrics(sweep, rolled):
    assert rolled.returncode == 0, rolled.stderr
    written = {}
    for name in RUNS:
        results = json.loads((sweep / name / "results.json").read_text())
        data = json.loads((sweep / name / "rollouts.json").read_text())
        written[name] = data
        assert data["checkpoint"] == results["checkpoint"] and data["config_hash"] == results["config_hash"]
        assert data["settings"] == rollouts.settings(1) and data["n_trajectories"] == 1
        assert list(data["per_env"]) == [ENV] and data["dataset_hashes"] == results["dataset_hashes"]
        assert all(math.isfinite(x) for x in _numbers(data))
        mean = data["mean"]
        for key in ("penetration_max_mm", "penetration_integral_mm_s", "reference_penetration_max_mm"):
            assert mean[key] is not None and mean[key] >= 0
        assert set(mean["open_loop_q_rms_rad"]) == {"1", "10", "100"}
        assert all(v is not None and v > 0 for v in mean["open_loop_q_rms_rad"].values())
        assert mean == data["per_env"][ENV]["mean"]  # one env: the pooled mean is the env's
        # the tip-height trace at the 100 Hz sample rate: 1 s of samples and the end state
        trace = data["per_env"][ENV]["trajectories"][0]["trace"]
        assert set(trace) == {"t_s", "reference_height_m", "model_height_m"}
        assert all(len(v) == 101 for v in trace.values()) and trace["t_s"][:3] == [0.0, 0.01, 0.02]
        assert trace["t_s"][-1] == 1.0
    assert written["pgnn"]["checkpoint"].endswith(".ckpt") and written["rigid_body"]["checkpoint"] == ""
    assert written["projected"]["checkpoint"].endswith(".ckpt")
    # the same test trajectory, so MuJoCo's own penetration is the same reference for both
    pgnn_traj, rigid_traj = (written[n]["per_env"][ENV]["trajectories"][0] for n in ("pgnn", "rigid_body"))
    assert pgnn_traj["index"] == rigid_traj["index"]
    # MuJoCo's penetration over each model's window (until it diverged): the rigid-body model never
    # diverges here, so its window is the whole trajectory and holds the other's
    assert pgnn_traj["reference_penetration_max_mm"] <= rigid_traj["reference_penetration_max_mm"]
    # contact-free MuJoCo dynamics track MuJoCo within millimetres over one second (measured 1.3 mm)
    assert written["rigid_body"]["mean"]["tracking_rms_mm"] < 20 and not rigid_traj["diverged"]
    lines = rolled.stdout.splitlines()
    assert lines[-1] == "3 runs evaluated, 0 up to date (skipped), 0 failed"
    header = next(i for i, line in enumerate(lines) if line.startswith("run "))
    assert "tracking RMS (mm)" in lines[header] and "diverged fraction" in lines[header]
    table = lines[header + 1 : -1]
    assert [row.split()[1] for row in table] == list(RUNS) and all("evaluated" in r for r in table)


def test_a_projected_model_is_rolled_out_through_its_projection(sweep):
    """In contact, what the harness integrates satisfies the projection's constraint with the harness's J_c."""
    run = sweep / "projected"
    network = DynamicsModule.load(str(RunDir(run).checkpoint_file(RunDir(run).read_results())))
    assert network.projection == "mass" and not network.hparams.get("second_order")
    datamodule = training.build_datamodule(RunDir(run).load_config())
    datamodule.setup("fit")
    network_predict, seen = network_predictor(network, build_scene(datamodule.envs[ENV])), []
    unprojected = PhysicalDynamics(network.net, network.normaliser)

    def recording(q, qd, tau, u, phi, **contact):
        qdd = network_predict(q, qd, tau, u, phi, **contact)
        with torch.no_grad():
            raw = unprojected(*(torch.from_numpy(a).float() for a in (q, qd, tau, u, phi))).double().numpy()
        seen.append((u, phi, contact["jc"], qdd, raw))
        return qdd

    evaluate_model(
        predict=recording,
        env_cfg=datamodule.envs[ENV],
        arrays=datamodule.datasets[ENV].arrays,
        trajectories=[int(datamodule.splits[ENV].test[0])],
    )
    u, phi, jc, qdd, raw = (np.concatenate(arrays) for arrays in zip(*seen, strict=True))
    contact = phi > 0.5
    s, s_raw = (np.einsum("bi,bij,bj->b", u, jc, a)[contact] for a in (qdd, raw))  # uᵀJ_c q̈, m/s²
    # measured: 21 % of the states in contact, 7 % of them violating before the projection, min s = margin - 2e-7
    assert contact.mean() > 0.1
    assert (s_raw < PROJECTION_MARGIN).mean() > 0.01  # the network alone accelerates into the plane ...
    assert s.min() > PROJECTION_MARGIN - 1e-4  # ... its projection does not (to float32 round-off)
    np.testing.assert_array_equal(qdd[~contact], raw[~contact])  # free: the projection leaves it as it is


def test_a_second_call_skips_up_to_date_runs(sweep, rolled, capsys):
    assert rolled.returncode == 0, rolled.stderr
    before = {p: p.read_text() for p in sweep.rglob("rollouts.json")}
    rollouts.main([str(sweep), "--trajectories", "1"])
    out = capsys.readouterr().out
    assert out.splitlines()[-1] == "0 runs evaluated, 3 up to date (skipped), 0 failed" and "up to date" in out
    assert {p: p.read_text() for p in sweep.rglob("rollouts.json")} == before
    results = json.loads((sweep / "pgnn" / "results.json").read_text())
    run = RunDir(sweep / "pgnn")
    assert run.rollouts_up_to_date(results, rollouts.settings(1))
    assert not run.rollouts_up_to_date(results, rollouts.settings(None))  # other settings: redo
    assert not run.rollouts_up_to_date({**results, "checkpoint": "other.ckpt"}, rollouts.settings(1))


def test_worker_processes_write_what_one_process_writes(sweep, rolled, tmp_path):
    """``--workers 2``: the runs' one data module is split between the 2 processes; every run is reported once."""
    assert rolled.returncode == 0, rolled.stderr
    copy_ = tmp_path / "sweep"
    shutil.copytree(sweep, copy_, ignore=shutil.ignore_patterns("rollouts.json"))
    done = subprocess.run(
        [sys.executable, "-m", "pgnn.rollouts", str(copy_), "--trajectories", "1", "--workers", "2"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=HANG_GUARD_S,
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[-1] == "3 runs evaluated, 0 up to date (skipped), 0 failed"
    reported = sorted(line.split("] ", 1)[1].split(":", 1)[0] for line in lines if line.startswith("["))
    assert [pathlib.Path(r).name for r in reported] == list(RUNS)
    for name in RUNS:
        alone, pooled = (json.loads((root / name / "rollouts.json").read_text()) for root in (sweep, copy_))
        del alone["wall_time_s"], pooled["wall_time_s"]
        assert pooled == alone, name


def test_the_runs_of_one_data_module_are_split_only_to_give_each_worker_a_task(sweep):
    dirs = [sweep / name for name in RUNS]  # one data module: the same scenario and data, no prior
    sizes = {workers: [len(task) for task in rollouts._tasks(dirs, workers)] for workers in (1, 2, 3, 4)}
    assert sizes == {1: [3], 2: [2, 1], 3: [1, 1, 1], 4: [1, 1, 1]}
    assert [d for task in rollouts._tasks(dirs, 2) for d in task] == dirs


def test_user_errors_exit_2_with_one_line(sweep, tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    broken = tmp_path / "broken"  # a run whose checkpoint is gone
    shutil.copytree(sweep / "pgnn", broken, ignore=shutil.ignore_patterns("checkpoints", "rollouts.json"))
    results = json.loads((broken / "results.json").read_text())
    results["checkpoint"] = str(tmp_path / "gone" / "best-001.ckpt")
    (broken / "results.json").write_text(json.dumps(results))
    for args, message in (
        ([str(tmp_path / "nope")], "does not exist"),
        ([str(empty)], "no finished run under"),
        ([str(broken)], "best-001.ckpt"),
        ([str(sweep), "--trajectories", "0"], "--trajectories 0 is invalid"),
    ):
        with pytest.raises(SystemExit) as exit_:
            rollouts.main(args)
        captured = capsys.readouterr()
        assert exit_.value.code == 2 and captured.out == "", args
        assert len(captured.err.splitlines()) == 1 and captured.err.startswith("error: ") and message in captured.err
    assert not (broken / "rollouts.json").exists()


def test_a_baseline_predictor_predicts_what_the_baseline_was_scored_with(tmp_path, data_dir):
    datamodule = training.build_datamodule(make_cfg(tmp_path, data_dir, "model=linear"))
    datamodule.setup("fit")
    rows = datamodule.parts["test"]
    inputs = baselines.physical_inputs(datamodule, part="test")
    u, phi = rows["u"].double().numpy(), rows["phi"].double().numpy()
    for name in baselines.BASELINES:
        predict = baselines.baseline_predictor(name, datamodule, env=ENV)
        ours = predict(inputs["q"], inputs["qd"], inputs["tau"], u, phi)
        scored = baselines.predict_baseline(name, datamodule, part="test").numpy()
        assert ours.shape == scored.shape == (100, 7) and ours.dtype == np.float64
        # linear: the scored inputs were standardised in float32, these in float64
        scale = np.abs(scored).max(axis=0)
        np.testing.assert_allclose(ours, scored, rtol=0, atol=1e-5 * scale.max(), err_msg=name)
    assert tables.ROLLOUT_HORIZONS == harness.OPEN_LOOP_HORIZONS  # the report's columns are the command's


def test_a_relative_data_dir_is_found_from_the_directory_training_started_in(tmp_path, monkeypatch):
    run = tmp_path / "run"
    (run / ".hydra").mkdir(parents=True)
    (run / ".hydra" / "config.yaml").write_text("paths:\n  data_dir: outputs/datasets\nseed: 3\n")
    monkeypatch.chdir(tmp_path)
    assert RunDir(run).load_config().paths.data_dir == str(tmp_path / "outputs" / "datasets")  # no hydra.yaml
    (run / ".hydra" / "hydra.yaml").write_text(
        "hydra:\n  run:\n    dir: ${now:%H}\n  runtime:\n    version: 1.3.2\n    cwd: /where/it/started\n"
    )
    cfg = RunDir(run).load_config()
    assert cfg.paths.data_dir == "/where/it/started/outputs/datasets" and cfg.seed == 3
    (run / ".hydra" / "config.yaml").write_text("paths:\n  data_dir: /absolute/datasets\n")
    assert RunDir(run).load_config().paths.data_dir == "/absolute/datasets"
