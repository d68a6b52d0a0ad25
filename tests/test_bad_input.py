"""Every user-facing input, given a bad value, gets one clear message and leaves nothing behind.

One table across the four commands: each row names the command, the bad input and a
fragment of the message, which must name the key and the value (and what is allowed).
"""

from __future__ import annotations

import json

import pytest
from helpers.configs import compose_generate, compose_train, run
from helpers.paths import REPO
from hydra.errors import ConfigCompositionException, MissingConfigException

import pgnn.bench
import pgnn.report
from pgnn.data import load_dataset
from pgnn.errors import ConfigError

CASES = [
    # python -m pgnn.train: training keys
    ("train", ["data.batch_size=0"], "data.batch_size = 0 is invalid: must be an integer >= 1"),
    ("train", ["data.batch_size=sixteen"], "data.batch_size = 'sixteen' is invalid"),
    ("train", ["data.steps_per_block=0"], "data.steps_per_block = 0 is invalid"),
    ("train", ["data.val_fraction=0"], "empty val set"),
    ("train", ["data.test_fraction=1.5"], "data.test_fraction = 1.5 is invalid"),
    ("train", ["trainer.max_epochs=0"], "trainer.max_epochs = 0 is invalid"),
    ("train", ["callbacks.early_stopping.patience=-1"], "callbacks.early_stopping.patience = -1 is invalid"),
    ("train", ["seed=-1"], "seed = -1 is invalid"),
    ("train", ["workers=0"], "workers = 0 is invalid"),
    ("train", ["torch_threads=0"], "torch_threads = 0 is invalid"),
    ("train", ["model.loss.penalty=l1"], "model.loss.penalty = 'l1' is invalid: allowed ['hinge', 'squared_hinge']"),
    ("train", ["model.loss.second_order=maybe"], "model.loss.second_order = 'maybe' is invalid"),
    ("train", ["lambda_schedule.value=-1"], "lambda_schedule.value = -1 is invalid"),
    ("train", ["lambda_imp=-5"], "lambda_imp = -5 is invalid: must be a finite number >= 0"),
    ("train", ["model.optimizer.lr=-0.001"], "model.optimizer.lr = -0.001 is invalid: torch.optim.Adam refuses it"),
    ("train", ["+model.optimizer.betas=[0.9,1.0]"], "model.optimizer.betas = [0.9, 1.0] is invalid"),
    ("train", ["lambda_schedule=warm", "lambda_schedule.gamma=1.5"], "lambda_schedule.gamma = 1.5 is invalid"),
    ("train", ["lambda_schedule=warm", "lambda_schedule.floor=600"], "lambda_schedule.floor = 600 is invalid"),
    ("train", ["lambda_schedule=cold", "lambda_schedule.off_epochs=2.5"], "lambda_schedule.off_epochs = 2.5"),
    ("train", ["scenario.train=[]"], "scenario.train = []"),
    ("train", ["scenario.train=[moon]"], "scenario names env 'moon', which is not in scenario.envs"),
    ("train", ["scenario.envs.flat_horizontal.n_trajectories=3"], "empty test set"),
    ("train", ["scenario.envs.flat_horizontal.period_s=-1"], "scenario.envs.flat_horizontal.period_s=-1 is invalid"),
    ("train", ["scenario.envs.flat_horizontal.circle.radii=[]"], "scenario.envs.flat_horizontal.circle.radii=[]"),
    ("train", ["scenario.envs.flat_horizontal.plane.incline_deg=120"], "plane.incline_deg=120 is invalid"),
    ("train", ["resume=/nonexistent/last.ckpt"], "checkpoint '/nonexistent/last.ckpt' does not exist"),
    # python -m pgnn.generate: generation keys
    ("generate", ["env.n_trajectories=2.5"], "env.n_trajectories=2.5 is invalid: allowed an integer >= 1"),
    ("generate", ["env.circle.radii=[0.05,-0.01]"], "env.circle.radii=[0.05, -0.01] is invalid"),
    ("generate", ["env.sim.timestep=fast"], "env.sim.timestep='fast' is invalid"),
    ("generate", ["env.controller.kd=-120"], "env.controller.kd=-120 is invalid"),
    ("generate", ["workers=0"], "workers=0 is invalid"),
    # unknown names in a config group: Hydra lists the choices
    ("compose", ["scenario=moon"], "Available options"),
    ("compose", ["model=transformer"], "Available options"),
    ("compose", ["lambda_schedule=lukewarm"], "Available options"),
    # python -m pgnn.report
    ("report", ["{empty}"], "no results.json under"),
    ("report", ["{missing}"], "does not exist"),
    ("report", ["{old_version}"], "written by another pgnn version (results format 0"),
    ("report", ["{not_json}"], "no usable results.json"),
    # python -m pgnn.bench
    ("bench", ["--epochs", "0"], "--epochs: must be an integer >= 1, got 0"),
    ("bench", ["--trajectories", "many"], "--trajectories: invalid _positive_int value: 'many'"),
    ("bench", ["--env", "flat_vertical"], "--env 'flat_vertical' is invalid"),
]


def _report_dirs(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    old = tmp_path / "old" / "job"
    old.mkdir(parents=True)
    (old / "results.json").write_text(json.dumps({"status": "ok", "format_version": 0, "test": {}}))
    broken = tmp_path / "broken" / "job"
    broken.mkdir(parents=True)
    (broken / "results.json").write_text("{ half a file")
    return {"empty": empty, "missing": tmp_path / "nope", "old_version": old.parent, "not_json": broken.parent}


def _expect_exit_2(main, argv, capsys) -> str:
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    return capsys.readouterr().err


@pytest.mark.parametrize(("command", "args", "message"), CASES, ids=[" ".join(c[1]) for c in CASES])
def test_bad_input_gets_one_clear_message_and_leaves_nothing(command, args, message, tmp_path, capsys):
    out, data = tmp_path / "out", tmp_path / "data"
    if command == "train":
        with pytest.raises(ConfigError) as err:
            run(out, data, *args)
        text = str(err.value)
        assert not data.exists(), "data was generated before the bad input was reported"
        assert not out.exists() or not any(out.rglob("results.json"))
    elif command == "generate":
        overrides = [a for a in args if not a.startswith("workers=")]
        workers = int(args[0].split("=")[1]) if args[0].startswith("workers=") else 1
        with pytest.raises(ConfigError) as err:
            load_dataset(compose_generate(*overrides).env, data_dir=data, workers=workers)
        text = str(err.value)
        assert not data.exists()
    elif command == "compose":
        with pytest.raises((ConfigCompositionException, MissingConfigException)) as err:
            compose_train(*args)
        text = str(err.value)
    elif command == "report":
        directory = _report_dirs(tmp_path)[args[0].strip("{}")]
        text = _expect_exit_2(pgnn.report.main, [str(directory)], capsys)
        assert not (directory / "REPORT.md").exists() and "Traceback" not in text
    else:
        text = _expect_exit_2(pgnn.bench.main, [*args, "--out", str(out / "bench.json")], capsys)
        assert not out.exists()
    assert message in text, text


def test_cli_bad_input_leaves_no_run_directory(tmp_path):
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-m", "pgnn.train", "data.batch_size=0", f"paths.output_dir={tmp_path}"],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 2 and "data.batch_size = 0 is invalid" in done.stderr
    assert "Traceback" not in done.stderr
    assert not list(tmp_path.rglob("*")), [str(p) for p in tmp_path.rglob("*")]
