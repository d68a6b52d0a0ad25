"""The console scripts (``[project.scripts]``): installed beside this interpreter, each running its command, and
Hydra's shell completion for the Hydra apps, asked as bash asks it (``COMP_LINE=... pgnn-train -sc query=bash``).

Expected completions are read from ``conf/`` (a config group's options are its YAML files), not from pgnn.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import pathlib
import subprocess
import sys

import pytest
from helpers.configs import compose_train
from helpers.paths import CONF
from helpers.processes import HANG_GUARD_S

import pgnn.bench
import pgnn.console_scripts
import pgnn.export
import pgnn.generate
import pgnn.report
import pgnn.rollouts
import pgnn.train

BIN = pathlib.Path(sys.executable).parent  # the environment's scripts directory (not resolved: a venv links python)
ARGPARSE = {"pgnn-report": pgnn.report, "pgnn-rollouts": pgnn.rollouts, "pgnn-export": pgnn.export}
ARGPARSE["pgnn-bench"] = pgnn.bench
HYDRA = {"pgnn-train": pgnn.console_scripts.train, "pgnn-generate": pgnn.console_scripts.generate}
HYDRA["pgnn-sensitivity"] = pgnn.console_scripts.sensitivity


def options(group: str) -> set[str]:
    """``group=<option>`` for each YAML file of ``conf/<group>/``: what Hydra offers after ``group=``."""
    return {f"{group}={path.stem}" for path in (CONF / group).glob("*.yaml")}


def script(name: str) -> pathlib.Path:
    path = BIN / name
    if not (path.is_file() and os.access(path, os.X_OK)):
        pytest.fail(
            f"{path} is not installed: run `pip install -e .` in the checkout (pyproject.toml [project.scripts])"
        )
    return path


def entry_point(name: str):
    (found,) = importlib.metadata.entry_points(group="console_scripts", name=name)
    return found.load()


def test_each_command_is_installed_and_points_at_its_main():
    for name, module in ARGPARSE.items():
        script(name)
        assert entry_point(name) is module.main
    for name, function in HYDRA.items():
        script(name)
        assert entry_point(name) is function


def query(name: str, line: str, monkeypatch, capsys) -> list[str]:
    """What ``COMP_LINE=<line> <name> -sc query=bash`` prints, through the installed entry point, in this process."""
    monkeypatch.setenv("COMP_LINE", line)
    monkeypatch.setattr(sys, "argv", [str(script(name)), "-sc", "query=bash"])
    capsys.readouterr()
    entry_point(name)()
    return capsys.readouterr().out.split()


@pytest.mark.parametrize(
    ("name", "line", "expected"),
    [
        ("pgnn-train", "pgnn-train model=", options("model")),
        ("pgnn-train", "pgnn-train experiment=", options("experiment")),
        ("pgnn-train", "pgnn-train lambda_schedule=", options("lambda_schedule")),
        (
            "pgnn-train",
            "pgnn-train scenario=flat lambda_schedule=c",
            {"lambda_schedule=cold", "lambda_schedule=constant"},
        ),
        ("pgnn-generate", "pgnn-generate env=", options("env")),
        ("pgnn-generate", "pgnn-generate regime=", options("regime")),
    ],
)
def test_completion_offers_the_options_of_a_config_group(name, line, expected, monkeypatch, capsys):
    assert {"model=pgnn", "model=ffnn"} <= options("model") and "experiment=table1" in options("experiment")
    assert set(query(name, line, monkeypatch, capsys)) == expected


def test_completion_offers_groups_keys_and_values(monkeypatch, capsys):
    assert "model=" in query("pgnn-train", "pgnn-train mod", monkeypatch, capsys)  # the group
    assert "model.optimizer.lr=" in query("pgnn-train", "pgnn-train model.optimizer.l", monkeypatch, capsys)
    # a value, from the config the words before it compose
    use_penalty = str(compose_train("model=ffnn").model.use_penalty).lower()
    line = "pgnn-train model=ffnn model.use_penalty="
    assert query("pgnn-train", line, monkeypatch, capsys) == [f"model.use_penalty={use_penalty}"]


def test_install_script_names_the_command(monkeypatch, capsys):
    for name in HYDRA:
        monkeypatch.setattr(sys, "argv", [str(script(name)), "-sc", "install=bash"])
        entry_point(name)()
        installed = capsys.readouterr().out
        assert installed.splitlines()[-1].endswith(f"complete -o nospace -o default -F hydra_bash_completion {name}")
        assert f"complete -p {name} " in installed.splitlines()[0]


def test_bash_completes_pgnn_train_from_another_directory(tmp_path):
    """The install script, eval'd in bash, as an interactive shell's Tab would run it (started elsewhere)."""
    script("pgnn-train")
    tab = (
        'eval "$(pgnn-train -sc install=bash)"\n'
        'COMP_LINE="pgnn-train model=" COMP_WORDS=(pgnn-train model=) COMP_CWORD=1 COMP_POINT=${#COMP_LINE}\n'
        'hydra_bash_completion\nprintf "%s\\n" "${COMPREPLY[@]}"\n'
    )
    done = subprocess.run(
        ["bash", "-c", tab],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env={**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}"},
        timeout=HANG_GUARD_S,
    )
    assert done.returncode == 0, done.stderr
    assert set(done.stdout.split()) == options("model"), done.stdout + done.stderr
    assert list(tmp_path.iterdir()) == []  # completing runs nothing and writes nothing


PROBE = """
import json, pickle, sys

def main():
    pass

if __name__ == "__main__":
    here = sys.modules["__main__"]
    print(json.dumps({
        "name": __name__, "spec": __spec__.name, "main_is_here": here.main is main, "function_module": main.__module__,
        "pickles_by_name": pickle.loads(pickle.dumps(main)) is main, "argv0": sys.argv[0],
    }))
"""


def test_a_hydra_script_runs_its_module_as_python_m_does(tmp_path, monkeypatch, capsys):
    """``run_as_main`` against Python's own ``python -m`` on the same module: the same ``__main__``, argv[0] kept."""
    (tmp_path / "probe_cli.py").write_text(PROBE)
    done = subprocess.run(
        [sys.executable, "-m", "probe_cli"], cwd=tmp_path, capture_output=True, text=True, timeout=HANG_GUARD_S
    )
    assert done.returncode == 0, done.stderr
    python_m = json.loads(done.stdout)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(sys, "argv", ["/somewhere/bin/pgnn-probe"])
    main_before = sys.modules["__main__"]
    pgnn.console_scripts.run_as_main("probe_cli")
    ours = json.loads(capsys.readouterr().out)
    assert sys.modules["__main__"] is main_before  # given back
    assert python_m.pop("argv0") == str(tmp_path / "probe_cli.py") and ours.pop("argv0") == "/somewhere/bin/pgnn-probe"
    assert (
        ours
        == python_m
        == {
            "name": "__main__",
            "spec": "probe_cli",
            "main_is_here": True,
            "function_module": "__main__",
            "pickles_by_name": True,
        }
    )


@pytest.mark.parametrize("name", sorted(ARGPARSE))
def test_argparse_entry_points_read_the_command_line(name, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", [str(script(name)), "--help"])
    with pytest.raises(SystemExit) as exit_info:
        entry_point(name)()  # as the script calls it: no argv, so argparse reads sys.argv
    assert exit_info.value.code == 0 and capsys.readouterr().out.startswith("usage: ")


def test_hydra_scripts_find_their_configs_from_another_directory(tmp_path):
    """``config_path="../conf"`` is found by the installed commands started outside the checkout (both at once)."""
    out = tmp_path / "outputs"
    commands = {
        "pgnn-generate": [str(script("pgnn-generate")), "env=flat_vertical", "--cfg", "job", "-p", "env.name"],
        "pgnn-train": [str(script("pgnn-train")), "data.batch_size=0", f"paths.output_dir={out}"],
    }
    procs = {
        name: subprocess.Popen(command, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for name, command in commands.items()
    }
    outputs = {name: (proc.communicate(timeout=HANG_GUARD_S), proc.returncode) for name, proc in procs.items()}
    (stdout, stderr), returncode = outputs["pgnn-generate"]
    assert returncode == 0 and stdout.strip() == "flat_vertical", stderr
    (stdout, stderr), returncode = outputs["pgnn-train"]  # composed and checked: refused before anything is written
    assert returncode == 2 and stderr.startswith("error: data.batch_size = 0 is invalid"), stderr
    assert [p for p in tmp_path.rglob("*") if p != out] == []  # at most paths.output_dir itself, empty


def test_without_the_checkouts_configs_the_hydra_scripts_say_how_to_install(tmp_path, monkeypatch, capsys):
    """A wheel (``pip install .`` without ``-e``) holds pgnn/ but not the checkout's conf/: one line, exit 2."""
    missing = tmp_path / "conf"
    monkeypatch.setattr(pgnn.console_scripts, "CONF", missing)
    for name, module in (
        ("pgnn-train", "pgnn.train"),
        ("pgnn-generate", "pgnn.generate"),
        ("pgnn-sensitivity", "pgnn.sensitivity"),
    ):
        monkeypatch.setattr(sys, "argv", [str(script(name))])
        with pytest.raises(SystemExit) as exit_info:
            entry_point(name)()
        assert exit_info.value.code == 2
        assert capsys.readouterr().err.splitlines() == [
            f"error: pgnn's Hydra configs are not at {missing}: install pgnn from its checkout with pip install -e ., "
            f"or run python -m {module} in the checkout"
        ]
