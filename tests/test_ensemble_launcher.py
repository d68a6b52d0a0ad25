"""``hydra/launcher=ensemble``: compatible jobs trained in groups, each job's files as with the basic launcher.

Real tiny multiruns (one epoch, eager step, the session's dataset); the two launchers' sweeps run side by side.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import yaml
from helpers.configs import TINY_ENV
from helpers.files import snapshot
from helpers.paths import REPO
from helpers.processes import HANG_GUARD_S, ProcessTree, assert_sweep_died_with_main, wait_for
from hydra.core.hydra_config import HydraConfig
from hydra.core.utils import setup_globals
from omegaconf import OmegaConf

from hydra_plugins.pgnn_ensemble_launcher import _composing
from hydra_plugins.pgnn_ensemble_launcher._grouping import Job, heaviest_first, make_groups
from hydra_plugins.pgnn_ensemble_launcher._manifest import MANIFEST_FILE, Manifest
from hydra_plugins.pgnn_ensemble_launcher._worker import PGNN_TASK, standalone_config
from pgnn import report
from pgnn.reporting.collect import collect

FAST = ["trainer.max_epochs=1", "trainer.compile=false", *TINY_ENV]
TABLE_SWEEP = ["seed=0,1", "model=ffnn,pgnn"]


def _command(out, data_dir, *args: str) -> list[str]:
    settings = [f"paths.data_dir={data_dir}", f"paths.output_dir={out}", *FAST]
    return [sys.executable, "-m", "pgnn.train", "-m", *settings, *args]


def _multirun(out, data_dir, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        _command(out, data_dir, *args), cwd=REPO, capture_output=True, text=True, timeout=HANG_GUARD_S
    )


def _job_dirs(sweep) -> list[str]:
    return sorted(str(p.parent.parent.relative_to(sweep)) for p in sweep.rglob(".hydra/config.yaml"))


def _launches(sweep) -> list[dict]:
    return json.loads((sweep / MANIFEST_FILE).read_text())["launches"]


@pytest.fixture(scope="module")
def twin_sweeps(tmp_path_factory, data_dir):
    """The same 4-job sweep through the basic and the ensemble launcher (at once: two cores)."""
    out = tmp_path_factory.mktemp("twins")
    sweeps = {launcher: out / launcher for launcher in ("basic", "ensemble")}
    running = {
        launcher: subprocess.Popen(
            _command(out, data_dir, *TABLE_SWEEP, f"hydra/launcher={launcher}", f"hydra.sweep.dir={sweep}"),
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for launcher, sweep in sweeps.items()
    }
    for launcher, process in running.items():
        output = process.communicate(timeout=HANG_GUARD_S)[0]
        assert process.returncode == 0, f"{launcher}:\n{output[-3000:]}"
    return sweeps


def _hydra_yaml(path, sweep) -> dict:
    """hydra.yaml without what names the launcher, with the sweep directory as ``<sweep>``."""
    hydra = yaml.safe_load(path.read_text().replace(str(sweep), "<sweep>"))["hydra"]
    del hydra["launcher"], hydra["runtime"]["choices"]["hydra/launcher"]
    del hydra["overrides"]["hydra"]  # hydra/launcher=..., hydra.sweep.dir=...
    return hydra


@pytest.mark.slow  # real multiruns (twin_sweeps)
def test_jobs_get_the_directories_configs_logs_and_results_the_basic_launcher_gives(twin_sweeps):
    basic, ensemble = twin_sweeps["basic"], twin_sweeps["ensemble"]
    jobs = _job_dirs(basic)
    assert len(jobs) == 4 and _job_dirs(ensemble) == jobs
    for job in jobs:
        for name in ("config.yaml", "overrides.yaml"):
            assert (ensemble / job / ".hydra" / name).read_text() == (basic / job / ".hydra" / name).read_text()
        assert _hydra_yaml(ensemble / job / ".hydra/hydra.yaml", ensemble) == _hydra_yaml(
            basic / job / ".hydra/hydra.yaml", basic
        )

        def files(sweep, job=job):
            return sorted(
                p.parent.name if p.name.startswith("events.out") else str(p.relative_to(sweep / job))
                for p in (sweep / job).rglob("*")
                if p.is_file()
            )

        assert files(ensemble) == files(basic)
        results = {s: json.loads((s / job / "results.json").read_text()) for s in (basic, ensemble)}
        assert results[ensemble].keys() == results[basic].keys() and results[ensemble]["status"] == "ok"
        assert f"-> {ensemble / job}" in (ensemble / job / "train.log").read_text()

    (launch,) = _launches(ensemble)
    (group,) = launch["groups"]  # FFNN and PGNN, both seeds: members of one group
    assert [m["dir"] for m in group["members"]] == [
        "flat/ffnn/constant/seed0_job0",
        "flat/pgnn/constant/seed0_job1",
        "flat/ffnn/constant/seed1_job2",
        "flat/pgnn/constant/seed1_job3",
    ]
    assert {m["status"] for m in group["members"]} == {"COMPLETED"} and launch["not_started"] == []

    report.main([str(ensemble)])
    assert (ensemble / "REPORT.md").is_file()
    sweep = collect([ensemble])
    assert sweep.finished_jobs == sweep.expected_jobs == 4 and not sweep.unfinished and not sweep.skipped


@pytest.mark.slow  # real multiruns (twin_sweeps, then a rerun)
def test_a_rerun_leaves_finished_jobs_alone_and_resumes_an_interrupted_one(twin_sweeps, data_dir):
    ensemble = twin_sweeps["ensemble"]
    interrupted = ensemble / "flat/pgnn/constant/seed1_job3"
    (interrupted / "results.json").unlink()  # what a killed group leaves: attempt.json, last.ckpt, no results
    finished = {job: snapshot(ensemble / job) for job in _job_dirs(ensemble) if job not in str(interrupted)}

    done = _multirun(ensemble.parent, data_dir, *TABLE_SWEEP, "hydra/launcher=ensemble", f"hydra.sweep.dir={ensemble}")
    assert done.returncode == 0, done.stderr[-3000:]
    assert {job: snapshot(ensemble / job) for job in finished} == finished
    resumed = json.loads((interrupted / "results.json").read_text())
    assert resumed["status"] == "ok" and resumed["resumed_from"] == str(interrupted / "checkpoints" / "last.ckpt")
    _, again = _launches(ensemble)
    assert [job["status"] for job in again["not_started"]] == ["FINISHED_BEFORE"] * 3
    ((member,),) = [g["members"] for g in again["groups"]]
    assert member["dir"] == "flat/pgnn/constant/seed1_job3" and member["status"] == "COMPLETED"


@pytest.mark.slow  # a real multirun (submitit groups)
def test_jobs_are_grouped_by_what_they_share_and_a_failing_job_fails_alone(tmp_path, data_dir):
    # batch size is shared by a group's members, λ is not; λ = 1e300 makes the loss infinite, -1 is rejected.
    # The groups run as submitit jobs (its local executor: one process per group, at once).
    sweep = tmp_path / "sweep"
    args = ["model=pgnn", "data.batch_size=16,32", "lambda_imp=50,1e300,-1", "hydra/launcher=ensemble"]
    args += [
        "hydra.launcher.executor=submitit",
        "hydra.launcher.cluster=local",
        f"hydra.launcher.timeout_min={HANG_GUARD_S // 60}",
    ]
    done = _multirun(tmp_path, data_dir, *args, f"hydra.sweep.dir={sweep}")
    assert done.returncode != 0  # Hydra reports the first failed job once every group is done
    assert "training loss became non-finite" in done.stderr

    (launch,) = _launches(sweep)
    assert launch["executor"] == "submitit (local)" and len({g["key"] for g in launch["groups"]}) == 2
    groups = launch["groups"]
    assert [[m["overrides"][-2:] for m in g["members"]] for g in groups] == [
        [["data.batch_size=16", "lambda_imp=50"], ["data.batch_size=16", "lambda_imp=1e+300"]],
        [["data.batch_size=32", "lambda_imp=50"], ["data.batch_size=32", "lambda_imp=1e+300"]],
    ]
    assert [[m["status"] for m in g["members"]] for g in groups] == [["COMPLETED", "FAILED"]] * 2
    for group in launch["groups"]:
        ok, diverged = group["members"]
        assert json.loads((sweep / ok["dir"] / "results.json").read_text())["status"] == "ok"
        assert diverged["error"].startswith("NonFiniteLossError")
        assert not (sweep / diverged["dir"] / "results.json").exists()
        assert (sweep / diverged["dir"] / "train.log").is_file()  # kept: it trained (as with the basic launcher)
    rejected = launch["not_started"]
    assert [job["overrides"][-1] for job in rejected] == ["lambda_imp=-1"] * 2
    for job in rejected:
        assert job["status"] == "FAILED" and "lambda_imp = -1 is invalid" in job["error"]
        assert not (sweep / job["dir"]).exists()
    assert list((sweep / ".submitit").iterdir())  # submitit's own files: the groups' pickles and logs


def test_launches_into_one_sweep_dir_at_once_each_keep_their_entry(tmp_path):
    """Two slices of a sweep side by side: each launch's entry survives the other's writes, in its place."""
    first = Manifest(tmp_path, {"n_jobs": 1}, [], [])
    second = Manifest(tmp_path, {"n_jobs": 2}, [], [])  # started before the first wrote anything
    first.write({})
    second.write({})
    first.write({})  # the first launch's end: its entry is replaced, the second's kept
    launches = _launches(tmp_path)
    assert [launch["n_jobs"] for launch in launches] == [1, 2]
    assert len({launch["id"] for launch in launches}) == 2
    Manifest(tmp_path, {"n_jobs": 3}, [], []).write({})  # a later launch goes after them
    assert [launch["n_jobs"] for launch in _launches(tmp_path)] == [1, 2, 3]


def test_a_bad_launcher_setting_is_one_error_line_before_any_directory_is_made(tmp_path, data_dir):
    done = _multirun(tmp_path, data_dir, "seed=0", "hydra/launcher=ensemble", "hydra.launcher.executor=slurm")
    assert done.returncode == 2
    assert done.stderr.strip() == "error: hydra.launcher.executor = 'slurm' is invalid: allowed ['local', 'submitit']"
    assert not list(tmp_path.iterdir())


def test_a_group_larger_than_max_members_is_split_into_near_equal_groups_in_sweep_order():
    jobs = [Job(n, None, None, ("a" if n != 3 else "b", ""), None, None) for n in range(8)]
    groups = make_groups(jobs, max_members=3)
    assert [[job.num for job in g.jobs] for g in groups] == [[0, 1, 2], [4, 5], [6, 7], [3]]
    assert [g.number for g in groups] == [0, 1, 2, 3]


def test_each_job_config_is_resolvable_alone_and_keeps_its_plain_interpolations():
    setup_globals()  # the hydra: resolver
    cfg = OmegaConf.create(
        {
            "output_dir": "${hydra:runtime.output_dir}",
            "tags": ["job ${hydra:job.num}", "fixed"],
            "callbacks": {"ckpt": {"dirpath": "${output_dir}/checkpoints"}},
        }
    )
    hydra_cfg = OmegaConf.create({"runtime": {"output_dir": "/sweep/job7"}, "job": {"num": 7}})
    try:
        HydraConfig.instance().cfg = OmegaConf.create({"hydra": hydra_cfg})
        pinned = standalone_config(cfg)
    finally:
        HydraConfig.instance().cfg = None
    plain = OmegaConf.to_container(pinned, resolve=False)
    assert plain["output_dir"] == "/sweep/job7" and plain["tags"] == ["job 7", "fixed"]
    assert plain["callbacks"]["ckpt"]["dirpath"] == "${output_dir}/checkpoints"  # as member_group_key expects
    assert pinned.callbacks.ckpt.dirpath == "/sweep/job7/checkpoints"
    assert OmegaConf.to_container(cfg, resolve=False)["output_dir"] == "${hydra:runtime.output_dir}"  # a copy
    assert OmegaConf.to_container(pinned, resolve=True)["tags"][0] == "job 7"  # no HydraConfig needed now


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="walks /proc")
@pytest.mark.slow  # a real multirun
def test_group_workers_stop_training_when_the_launcher_is_killed(tmp_path, data_dir):
    out = tmp_path / "out"
    args = ["data.batch_size=16,32", "hydra/launcher=ensemble", "hydra.launcher.n_jobs=2"]
    command = _command(out, data_dir, *args, "trainer.max_epochs=1000", "callbacks.early_stopping=null")
    with ProcessTree(command, tmp_path / "sweep.log", cwd=REPO) as tree:

        def both_groups_training() -> bool:
            return len({p.parents[1] for p in out.glob("multirun/*/flat/pgnn/constant/*/checkpoints/*.ckpt")}) == 2

        wait_for(both_groups_training, what="both groups to write a checkpoint", step=0.2, running=tree)
        workers = tree.children("spawn_main")
        assert len(workers) == 2, f"expected 2 group workers started by the launcher, got {workers}"
        assert_sweep_died_with_main(tree, out, workers, quiet_s=1.0)


def test_groups_start_heaviest_first():
    # Table 1's shape: 'all' trains on 3 envs (3x the samples of flat or incline)
    key = {n: ("flat" if n < 6 else "all" if n < 12 else "incline", "") for n in range(18)}
    jobs = [Job(n, None, None, key[n], None, None) for n in range(18)]
    work = {"all": 3.0, "flat": 1.0, "incline": 1.0}
    groups = heaviest_first(make_groups(jobs, max_members=128), lambda g: work[g.jobs[0].group_key[0]])
    assert [[job.num for job in g.jobs] for g in groups] == [list(range(6, 12)), list(range(6)), list(range(12, 18))]
    assert [g.number for g in groups] == [0, 1, 2]


def _sweep_hydra_test_app(task_function, sweep_dir, *overrides: str, a: str = "0,1") -> list:
    """A multirun of Hydra's own test app (``hydra.test_utils``' ``compose`` config: foo, bar) over ``+a``
    with ``task_function``, as Hydra's test runner starts one; its JobReturns."""
    from hydra._internal.hydra import Hydra
    from hydra.core.global_hydra import GlobalHydra

    hydra_app = Hydra.create_main_hydra_file_or_module(
        calling_file=None, calling_module="hydra.test_utils.a_module", config_path="configs", job_name="a_module"
    )
    try:
        (returns,) = hydra_app.multirun(
            config_name="compose",
            task_function=task_function,
            overrides=[f"+a={a}", "hydra.job.chdir=false", f"hydra.sweep.dir={sweep_dir}", *overrides],
        )
    finally:
        GlobalHydra().clear()
    return returns


def _foo_plus_a(cfg):
    return cfg.foo + cfg.a


def _named_as_pgnn_train(cfg):  # what the launcher takes for pgnn.train's task function
    return cfg.foo + cfg.a


_named_as_pgnn_train.__module__, _named_as_pgnn_train.__qualname__ = PGNN_TASK


@pytest.mark.usefixtures("hydra_restore_singletons")
@pytest.mark.parametrize(
    ("task_function", "why"),
    [
        (_foo_plus_a, "the task function is test_ensemble_launcher._foo_plus_a, not pgnn.train.main"),
        (_named_as_pgnn_train, "pgnn.training.plan_job cannot read its config (ConfigAttributeError: Key 'output_dir'"),
    ],
    ids=["another task function", "not a pgnn training config"],
)
def test_jobs_it_cannot_stack_run_one_at_a_time_as_the_basic_launcher_runs_them(tmp_path, capsys, task_function, why):
    basic = _sweep_hydra_test_app(task_function, tmp_path / "basic", "hydra/launcher=basic")
    ensemble = _sweep_hydra_test_app(task_function, tmp_path / "ensemble", "hydra/launcher=ensemble")
    console = capsys.readouterr().out

    assert [r.return_value for r in ensemble] == [r.return_value for r in basic] == [10, 11]
    for ours, theirs in zip(ensemble, basic, strict=True):
        assert (ours.status, ours.overrides, ours.cfg, ours.task_name, ours.working_dir) == (
            theirs.status,
            theirs.overrides,
            theirs.cfg,
            theirs.task_name,
            theirs.working_dir,  # run_job: not changed (hydra.job.chdir=false)
        )
    for job in ("0", "1"):
        for name in ("config.yaml", "overrides.yaml"):
            ours, theirs = (tmp_path / s / job / ".hydra" / name for s in ("ensemble", "basic"))
            assert ours.read_text() == theirs.read_text()
        assert (tmp_path / "ensemble" / job / "a_module.log").is_file()  # run_job's job logging
    said = [line for line in console.splitlines() if why in line]
    if task_function is _foo_plus_a:
        assert len(said) == 1  # one line for the launch
        assert not (tmp_path / "ensemble" / MANIFEST_FILE).exists()  # as the basic launcher: nothing of its own
    else:
        assert len(said) == 2  # each job's line says why it runs alone
        (launch,) = _launches(tmp_path / "ensemble")
        assert launch["groups"] == [] and launch["not_started"] == []
        assert [(j["dir"], j["status"]) for j in launch["one_at_a_time"]] == [("0", "COMPLETED"), ("1", "COMPLETED")]
        assert all(j["why"].startswith(why) for j in launch["one_at_a_time"])


@pytest.mark.usefixtures("hydra_restore_singletons")
def test_many_jobs_are_composed_in_several_processes_as_the_basic_launcher_composes_them(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(_composing, "JOBS_PER_COMPOSER", 4)  # 64 in a launch: a small sweep composes here
    jobs = 2 * 4  # the fewest that two composing processes take
    a = f"range(0,{jobs})"
    basic = _sweep_hydra_test_app(_named_as_pgnn_train, tmp_path / "basic", "hydra/launcher=basic", a=a)
    ensemble = _sweep_hydra_test_app(
        _named_as_pgnn_train, tmp_path / "ensemble", "hydra/launcher=ensemble", "hydra.launcher.n_jobs=2", a=a
    )
    assert f"composed the {jobs} jobs in 2 local processes" in capsys.readouterr().out
    assert [r.return_value for r in ensemble] == [r.return_value for r in basic] == [10 + i for i in range(jobs)]
    for ours, theirs in zip(ensemble, basic, strict=True):
        assert (ours.overrides, ours.cfg, ours.hydra_cfg.hydra.job.num) == (
            theirs.overrides,
            theirs.cfg,
            theirs.hydra_cfg.hydra.job.num,
        )
    for job in ("0", str(jobs - 1)):
        ours, theirs = (tmp_path / s / job / ".hydra" / "config.yaml" for s in ("ensemble", "basic"))
        assert ours.read_text() == theirs.read_text()
