"""Processes that pgnn starts die with the process that started them, however it was killed.

Real processes and real ``kill -9``; descendants are collected before the kill by walking the
ppid links in /proc (orphans are re-parented, so afterwards only the pid, checked together with
its start time against pid reuse, identifies them). Linux only.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from helpers.paths import REPO
from helpers.processes import (
    HANG_GUARD_S,
    SCRIPT_LIFETIME_S,
    ProcessTree,
    alive,
    assert_all_exit,
    assert_sweep_died_with_main,
    cmdline,
    stat,
    wait_for,
)

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="walks /proc")


def test_generation_workers_and_resource_tracker_exit_when_the_main_process_is_killed(tmp_path):
    data = tmp_path / "data"
    command = [sys.executable, "-m", "pgnn.generate", "env=flat_horizontal", "env.n_trajectories=8"]
    command += ["env.period_s=1", "workers=2", f"paths.data_dir={data}"]
    with ProcessTree(command, tmp_path / "generate.log", cwd=REPO) as tree:

        def busy_workers():  # both spawn workers have imported pgnn and are working (IK, then rollouts)
            workers = tree.children("spawn_main")
            return workers if len(workers) == 2 and all(w.cpu_s >= 0.3 for w in workers.values()) else None

        workers = wait_for(busy_workers, what="two busy generation workers", running=tree)
        assert any("resource_tracker" in cmdline(pid) for pid in tree.refresh())
        killed_at = tree.kill_main()
        after = assert_all_exit(tree, killed_at)
        print(f"generation: every descendant gone {after:.2f} s after kill -9")
        log = tree.log.read_text(errors="replace")
        for pid in workers:
            assert f"pgnn: parent process {tree.main.pid} died; process {pid} exits with it" in log
        assert not list(data.glob("flat_horizontal-*/meta.json")), "killed too late: the dataset was complete"


@pytest.mark.slow  # a real joblib sweep
def test_joblib_sweep_workers_stop_training_when_the_main_process_is_killed(tmp_path, data_dir):
    out = tmp_path / "out"
    command = [sys.executable, "-m", "pgnn.train", "-m", "scenario=flat", "seed=0,1", "hydra/launcher=joblib"]
    command += ["hydra.launcher.n_jobs=2", "scenario.envs.flat_horizontal.n_trajectories=6"]
    command += ["scenario.envs.flat_horizontal.period_s=1", "trainer.max_epochs=1000", "callbacks.early_stopping=null"]
    command += [f"paths.output_dir={out}", f"paths.data_dir={data_dir}"]
    with ProcessTree(command, tmp_path / "sweep.log", cwd=REPO) as tree:

        def both_jobs_training() -> bool:  # the logger writes its first event when fit starts
            events = out.glob("multirun/*/flat/pgnn/constant/seed*_job*/tensorboard/events.out.tfevents.*")
            return {p.parts[-3] for p in events} == {"seed0_job0", "seed1_job1"}

        wait_for(both_jobs_training, what="both jobs to start training", step=0.2, running=tree)
        workers = tree.children("popen_loky_posix")
        assert len(workers) == 2, f"expected 2 loky workers started by the main process, got {workers}"
        after = assert_sweep_died_with_main(tree, out, workers, quiet_s=2.0)
        print(f"joblib sweep: every descendant gone {after:.2f} s after kill -9")


# The child is started from a thread that ends at once (as loky's manager thread may do): a
# parent-death signal tied to that thread would kill it; following the parent process must not.
_PARENT = """
import os, pathlib, subprocess, sys, threading, time
import pgnn
started = []
def start():
    started.append(subprocess.Popen([sys.executable, "-c", {child!r}]))
thread = threading.Thread(target=start)
thread.start()
thread.join()
time.sleep({lifetime})
"""
_CHILD = """
import os, pathlib, subprocess, sys, time
{prelude}
import pgnn.lifetime
subprocess.Popen([sys.executable, "-c", {grandchild!r}])
pathlib.Path({flag!r}).write_text(str(pgnn.lifetime.armed()))
time.sleep({lifetime})
"""
_GRANDCHILD = """
import pathlib, time
import pgnn.lifetime
pathlib.Path({flag!r}).write_text(str(pgnn.lifetime.armed()))
time.sleep({lifetime})
"""


@pytest.mark.parametrize(
    "watchdog",
    [
        "pidfd",
        # where os.pidfd_open is missing (macOS, old kernels) the watchdog polls os.getppid()
        "polling",
    ],
)
def test_a_child_of_a_pgnn_process_and_its_own_child_exit_when_it_is_killed(tmp_path, watchdog):
    flags = tmp_path / "child.flag", tmp_path / "grandchild.flag"
    grandchild = _GRANDCHILD.format(flag=str(flags[1]), lifetime=SCRIPT_LIFETIME_S)
    prelude = "del os.pidfd_open" if watchdog == "polling" else ""
    child = _CHILD.format(prelude=prelude, grandchild=grandchild, flag=str(flags[0]), lifetime=SCRIPT_LIFETIME_S)
    parent = textwrap.dedent(_PARENT.format(child=child, lifetime=SCRIPT_LIFETIME_S))
    with ProcessTree([sys.executable, "-c", parent], tmp_path / "parent.log") as tree:
        wait_for(lambda: all(f.exists() for f in flags), what="child and grandchild to start", running=tree)
        assert [f.read_text() for f in flags] == ["True", "True"]
        time.sleep(0.6)  # longer than a polling interval: the ended thread must not count as a dead parent
        assert len(tree.refresh()) == 2, tree.log.read_text()
        killed_at = tree.kill_main()
        assert_all_exit(tree, killed_at)
        assert f"pgnn: parent process {tree.main.pid} died" in tree.log.read_text()


# A worker killed with its parent before it imported pgnn (python start-up, the spawn bootstrap).
_LATE_CHILD = """
import pathlib, time
for _ in range({lifetime} * 50):
    if pathlib.Path({go!r}).exists():
        break
    time.sleep(0.02)
import pgnn
pathlib.Path({flag!r}).write_text("imported pgnn and kept running")
time.sleep({lifetime})
"""


def test_a_child_whose_pgnn_parent_died_before_it_imported_pgnn_exits_when_it_does(tmp_path):
    go, flag = tmp_path / "go", tmp_path / "child.flag"
    child = _LATE_CHILD.format(go=str(go), flag=str(flag), lifetime=SCRIPT_LIFETIME_S)
    parent = f"import subprocess, sys, time\nimport pgnn\nsubprocess.Popen([sys.executable, '-c', {child!r}])\n"
    parent += f"time.sleep({SCRIPT_LIFETIME_S})\n"
    with ProcessTree([sys.executable, "-c", parent], tmp_path / "parent.log") as tree:
        wait_for(tree.refresh, what="the child to start", running=tree)
        killed_at = tree.kill_main()
        go.touch()
        assert_all_exit(tree, killed_at)
        assert not flag.exists()
        assert f"pgnn: parent process {tree.main.pid} died" in tree.log.read_text()


# Started by a launcher that names a parent in PGNN_PARENT_PROCESS that is not its real parent,
# then exits, leaving the child to be re-parented. The child must not take that as its parent dying.
_LAUNCHER = """
import os, pathlib, subprocess, sys, time
from pgnn import lifetime
pid, start, boot = lifetime.identity(os.getpid()).split(":")
env = dict(os.environ)
stale = {stale!r}
if stale is None:
    env.pop(lifetime.ENV_VAR)
else:
    env[lifetime.ENV_VAR] = stale.format(pid=pid, start=start, boot=boot, other=lifetime.identity(os.getppid()))
child = subprocess.Popen([sys.executable, "-c", {child!r}], env=env)
pathlib.Path({pid_file!r}).write_text(str(child.pid))
for _ in range({polls}):  # exit only once the child has decided whether to follow this process
    if pathlib.Path({flag!r}).exists():
        break
    time.sleep(0.05)
"""


@pytest.mark.parametrize(
    "stale",
    [
        pytest.param(None, id="no variable (started from a shell, e.g. with nohup)"),
        pytest.param("{other}", id="another process (a variable inherited through a non-pgnn parent)"),
        pytest.param("{pid}:0:{boot}", id="same pid, other start time (pid reused)"),
        pytest.param("{pid}:{start}:other-boot-id", id="same pid on another machine (SLURM copies the environment)"),
    ],
)
def test_a_process_whose_parent_is_not_the_named_pgnn_process_outlives_its_parent(tmp_path, stale):
    flag, pid_file = tmp_path / "child.flag", tmp_path / "child.pid"
    child = _GRANDCHILD.format(flag=str(flag), lifetime=SCRIPT_LIFETIME_S)
    launcher = textwrap.dedent(
        _LAUNCHER.format(stale=stale, child=child, pid_file=str(pid_file), flag=str(flag), polls=HANG_GUARD_S * 20)
    )
    child = None
    try:
        subprocess.run([sys.executable, "-c", launcher], check=True, timeout=HANG_GUARD_S)  # it has exited
        child_pid = int(pid_file.read_text())
        child_stat = stat(child_pid)
        assert child_stat is not None, "the child exited with the process that started it"
        child = child_pid, child_stat.start
        assert flag.read_text() == "False"
        time.sleep(1.0)  # longer than a polling interval
        assert alive(*child), "the child exited when the process that started it did"
    finally:
        if child is not None and alive(*child):
            os.kill(child[0], signal.SIGKILL)
