"""Waiting on real processes, and the trees of processes they start (read from /proc; Linux only for trees).

Every bound here is a guard against a hang, never a speed test: a busy 2-core machine stays well within it.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from typing import NamedTuple, TypeVar

import pytest

from helpers.paths import REPO

HANG_GUARD_S = 1800  # seconds: a subprocess or a wait that takes longer has hung (training, generating, starting)
EXIT_WITHIN_S = 120.0  # kill -9 of the main process -> none of its descendants left
# helper scripts end by themselves even if a test's clean-up failed; long after EXIT_WITHIN_S, so that a
# script that merely ended can never pass for one that followed its parent
SCRIPT_LIFETIME_S = 600

T = TypeVar("T")


class Proc(NamedTuple):
    """One process as /proc/<pid>/stat describes it."""

    ppid: int
    state: str
    start: int  # clock ticks after boot: with the pid, names one process (pids are reused)
    cpu_s: float
    group: int


def stat(pid: int) -> Proc | None:
    """The process ``pid`` now, or None if there is none."""
    try:
        fields = pathlib.Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    cpu_s = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return Proc(int(fields[1]), fields[0], int(fields[19]), cpu_s, int(fields[2]))


def _all_stats() -> dict[int, Proc]:
    stats = {int(p.name): stat(int(p.name)) for p in pathlib.Path("/proc").iterdir() if p.name.isdigit()}
    return {pid: st for pid, st in stats.items() if st is not None}


def cmdline(pid: int) -> str:
    """The command line of ``pid`` ("" once it is gone)."""
    try:
        return pathlib.Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def alive(pid: int, start: int) -> bool:
    """The process that had ``pid`` and started at ``start`` is still running (not a zombie)."""
    st = stat(pid)
    return st is not None and st.start == start and st.state not in "ZX"


def python_m(module: str, *args: str, cwd: pathlib.Path = REPO, **env: str) -> subprocess.CompletedProcess:
    """``python -m module *args`` run to its end in ``cwd`` with this checkout on PYTHONPATH; text output captured."""
    return subprocess.run(
        [sys.executable, "-m", module, *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(REPO), **env},
        timeout=HANG_GUARD_S,
    )


def wait_for(
    predicate: Callable[[], T],
    *,
    what: str,
    running: subprocess.Popen | ProcessTree | None = None,
    timeout: float = HANG_GUARD_S,
    step: float = 0.05,
) -> T:
    """``predicate()``'s value once it is true.

    Fails as soon as ``running`` (a process, or a tree's main process) has exited first, with the end of its
    output, and after ``timeout`` s (a hang).
    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        if running is not None:
            ended = _ended(running)
            if ended is not None:
                raise AssertionError(f"exited ({ended[0]}) before {what}:\n{ended[1][-3000:]}")
        time.sleep(step)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def _ended(running: subprocess.Popen | ProcessTree) -> tuple[int, str] | None:
    """(exit code, output) once ``running`` has exited; None while it runs."""
    if isinstance(running, ProcessTree):
        if running.main.poll() is None:
            return None
        return running.main.returncode, running.log.read_text(errors="replace")
    if running.poll() is None:
        return None
    stdout, stderr = running.communicate()
    return running.returncode, stderr if stderr is not None else stdout or ""


class ProcessTree:
    """A started command and every descendant seen so far (pid -> start time), killed on exit.

    Descendants are found by walking the ppid links in /proc before a kill (orphans are re-parented, so
    afterwards only the pid, checked together with its start time against pid reuse, identifies them).
    """

    def __init__(self, command: list[str], log: pathlib.Path, **popen) -> None:
        self.log = log
        with log.open("wb") as out:  # a file, not a pipe: a full pipe would stall the processes
            # its own process group only so that clean-up finds descendants a failed test never saw
            self.main = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, start_new_session=True, **popen)
        main_stat = stat(self.main.pid)
        self.seen = {self.main.pid: main_stat.start} if main_stat else {}

    def refresh(self) -> dict[int, Proc]:
        """Descendants alive now (pid -> stat), remembered in ``seen``."""
        stats = _all_stats()
        tree = {self.main.pid}
        grew = True
        while grew:
            found = {pid for pid, st in stats.items() if st.ppid in tree and alive(pid, st.start)} - tree
            tree |= found
            grew = bool(found)
        tree.discard(self.main.pid)
        for pid in tree:
            self.seen.setdefault(pid, stats[pid].start)
        return {pid: stats[pid] for pid in tree}

    def children(self, marker: str) -> dict[int, Proc]:
        """Direct children whose command line contains ``marker``."""
        return {pid: st for pid, st in self.refresh().items() if st.ppid == self.main.pid and marker in cmdline(pid)}

    def kill_main(self) -> float:
        """``kill -9`` the main process (after one last look at its descendants); returns when."""
        self.refresh()
        os.kill(self.main.pid, signal.SIGKILL)
        killed_at = time.monotonic()
        self.main.wait(timeout=HANG_GUARD_S)
        return killed_at

    def left_alive(self) -> list[str]:
        """The descendants seen so far that still run."""
        return [
            f"{pid}: {cmdline(pid)[:120]}"
            for pid, start in self.seen.items()
            if pid != self.main.pid and alive(pid, start)
        ]

    def __enter__(self) -> ProcessTree:
        return self

    def __exit__(self, *exc) -> None:
        if self.main.poll() is None:
            self.refresh()
            self.main.kill()
            self.main.wait(timeout=HANG_GUARD_S)
        main_start = self.seen.get(self.main.pid, 0)
        stats = _all_stats().items()
        group = {pid: st.start for pid, st in stats if st.group == self.main.pid and st.start >= main_start}
        for pid, start in {**self.seen, **group}.items():
            if alive(pid, start):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)


def assert_all_exit(tree: ProcessTree, killed_at: float) -> float:
    """Wait until no descendant is alive; returns how long that took after the kill."""
    try:
        wait_for(lambda: not tree.left_alive(), timeout=EXIT_WITHIN_S, what="the descendants to exit")
    except AssertionError:
        pytest.fail(f"alive {EXIT_WITHIN_S} s after kill -9 of the main process: {tree.left_alive()}")
    return time.monotonic() - killed_at


def _mtimes(root: pathlib.Path) -> dict[str, int]:
    return {str(p): p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file()}


def assert_sweep_died_with_main(tree: ProcessTree, out: pathlib.Path, workers: list[int], *, quiet_s: float) -> float:
    """kill -9 the main process of a sweep writing into ``out``: every descendant exits, no file in
    ``out`` changes afterwards, no job finished, and each worker said why it exited. Returns the exit delay."""
    killed_at = tree.kill_main()
    after = assert_all_exit(tree, killed_at)
    before = _mtimes(out)
    time.sleep(quiet_s)
    assert _mtimes(out) == before, "files in the sweep directory changed after its processes were killed"
    assert not list(out.rglob("results.json"))
    log = tree.log.read_text(errors="replace")
    for pid in workers:
        assert f"pgnn: parent process {tree.main.pid} died; process {pid} exits with it" in log
    return after
