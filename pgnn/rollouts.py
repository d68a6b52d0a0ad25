"""Closed-loop rollouts of trained runs: ``python -m pgnn.rollouts <run or sweep dir> [...] [--trajectories N]``.

Every run directory under the given directories (``results.json`` with status ok and
``.hydra/config.yaml``, as ``python -m pgnn.train`` leaves them) is rolled out in the data
generation's computed-torque controller on its test trajectories (``pgnn.sim.evaluation``), with
the run's own config: the data module it was tested with (same datasets, same test
trajectories) and its model (the checkpoint of a network; a baseline refitted as it was scored).
The scores go to ``<run dir>/rollouts.json``; a run whose rollouts.json already holds the same
checkpoint, config and settings is skipped. The runs of one test set (env, dataset and test
trajectories) are rolled out together, in lockstep (``pgnn.training.rollouts.evaluate_runs``: one model
call per simulation step for all of them). ``--workers N`` rolls the runs of each data module out as
one task in a pool of N spawned processes of one torch thread each, and reports each run when it is
written. ``python -m pgnn.report`` shows the scores as its "Closed-loop rollouts" table.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import multiprocessing
import os
import pathlib
import queue
import sys
from collections.abc import Sequence

import torch

from pgnn.errors import ConfigError
from pgnn.reporting.collect import Run
from pgnn.run_dir import CONFIG_FILE, RunDir, find_run_dirs
from pgnn.training.rollouts import (
    evaluate_run,
    evaluate_runs,
    evaluate_runs_of_one_datamodule,
    pooled_mean,
    runs_by_datamodule,
    settings,
)

__all__ = ["evaluate_run", "evaluate_runs", "find_runs", "main", "pooled_mean", "settings"]


def find_runs(directories: Sequence[pathlib.Path]) -> tuple[list[pathlib.Path], list[str]]:
    """The run directories under ``directories`` (each one a run or a sweep), sorted, and why others are not runs.

    Raises:
        ConfigError: a directory does not exist or holds no finished run.
    """
    runs: list[pathlib.Path] = []
    notes: list[str] = []
    for root in directories:
        if not root.is_dir():
            raise ConfigError(f"directory {str(root)!r} does not exist")
        found = []
        for run in find_run_dirs(root):
            results = run.read_results()
            status = results.get("status") if results is not None else "unreadable"
            if status != "ok":
                notes.append(f"{run.path}: results.json has status {status!r}, not a finished run")
            elif not run.has_config():
                notes.append(f"{run.path}: no {CONFIG_FILE} (not written by python -m pgnn.train)")
            else:
                found.append(run.path)
        if not found:
            raise ConfigError(
                f"no finished run under {str(root)!r}: a run directory holds results.json with status ok and "
                f"{CONFIG_FILE}, as python -m pgnn.train writes them"
            )
        runs += [r for r in found if r not in runs]
    return runs, notes


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m pgnn.rollouts",
        description="Roll trained runs out in the computed-torque controller; write <run dir>/rollouts.json.",
    )
    parser.add_argument("directories", nargs="+", type=pathlib.Path, help="run or sweep directories")
    parser.add_argument(
        "--trajectories", type=int, default=None, metavar="N", help="the first N test trajectories of each test env"
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=1,
        metavar="N",
        help="roll out in N processes, the runs of one data module in lockstep in one of them",
    )
    args = parser.parse_args(argv)
    try:
        for name, value in (("--trajectories", args.trajectories), ("--workers", args.workers)):
            if value is not None and value < 1:
                raise ConfigError(f"{name} {value} is invalid: give an integer >= 1")
        runs, notes = find_runs(args.directories)
        wanted = settings(args.trajectories)
        todo, rows = [], {}
        for run_dir in runs:
            run = RunDir(run_dir)
            results = run.read_results()
            run.checkpoint_file(results)  # a missing checkpoint stops here, before any long work
            if run.rollouts_up_to_date(results, wanted):
                rows[run_dir] = _row(run_dir, results, run.read_rollouts(results)[0], "up to date")
            else:
                todo.append(run_dir)
                rows[run_dir] = None
    except ConfigError as err:
        _fail(err)
    for note in notes:
        print(f"skipping {note}")
    failures = []
    for i, (run_dir, outcome) in enumerate(_evaluate_all(todo, args.trajectories, args.workers), 1):
        results = RunDir(run_dir).read_results()
        if isinstance(outcome, ConfigError):
            failures.append(f"error: {outcome}")
            print(failures[-1], file=sys.stderr)
            rows[run_dir] = _row(run_dir, results, None, "error")
            continue
        print(
            f"[{i}/{len(todo)}] {_shown(run_dir)}: {outcome['n_trajectories']} test "
            f"trajector{'y' if outcome['n_trajectories'] == 1 else 'ies'} rolled out in {outcome['wall_time_s']:.1f} s"
        )
        rows[run_dir] = _row(run_dir, results, outcome, "evaluated")
    _print_table([r for r in rows.values() if r is not None])
    evaluated = sum(r is not None and r["status"] == "evaluated" for r in rows.values())
    up_to_date = sum(r is not None and r["status"] == "up to date" for r in rows.values())
    print(f"{evaluated} runs evaluated, {up_to_date} up to date (skipped), {len(failures)} failed")
    if failures:
        sys.exit(2)


def _evaluate_all(todo: list[pathlib.Path], trajectories: int | None, workers: int):
    """(run dir, rollouts dict or the ConfigError that stopped it), each as soon as it is written.

    The runs are rolled out in lockstep (``evaluate_runs``). With ``workers`` > 1 the runs of each data
    module are a task (``_tasks``), the pool's processes take the tasks largest first, and each run's
    outcome comes back through a queue the moment it is written, not when its task ends.
    """
    if workers == 1 or len(todo) <= 1:
        if todo:
            _one_thread()
        yield from evaluate_runs(todo, trajectories=trajectories)
        return
    tasks = _tasks(todo, workers)
    # spawn, not fork: this process may hold torch or MuJoCo state that forking would copy
    context = multiprocessing.get_context("spawn")
    outcomes = context.Queue()
    with concurrent.futures.ProcessPoolExecutor(
        max_workers=min(workers, len(tasks)), mp_context=context, initializer=_start_worker, initargs=(outcomes,)
    ) as pool:
        futures = [pool.submit(_evaluate_task, task, trajectories) for task in tasks]
        for _ in todo:
            yield _next_outcome(outcomes, futures)
        for future in futures:
            future.result()  # a task that failed after its last run


def _tasks(todo: list[pathlib.Path], workers: int) -> list[list[pathlib.Path]]:
    """The runs of each data module, largest first; the largest halved until there are ``workers`` tasks.

    Runs of one data module share its loading and their locksteps; a split one is loaded by each half (the
    same numbers: a row never depends on the rows beside it).
    """
    tasks = sorted(runs_by_datamodule(todo), key=len, reverse=True)
    while len(tasks) < workers and len(tasks[0]) > 1:
        largest = tasks.pop(0)
        half = (len(largest) + 1) // 2
        tasks = sorted([*tasks, largest[:half], largest[half:]], key=len, reverse=True)
    return tasks


def _next_outcome(outcomes, futures: list[concurrent.futures.Future]):
    """The next (run dir, outcome) from the workers; a task's exception once nothing more is queued."""
    while True:
        try:
            return outcomes.get(timeout=1.0)
        except queue.Empty:
            pass
        for future in futures:
            if future.done() and future.exception() is not None:
                raise future.exception()


_OUTCOMES = None  # a worker's end of the queue (``_start_worker``)


def _start_worker(outcomes) -> None:
    global _OUTCOMES
    _OUTCOMES = outcomes
    _one_thread()


def _one_thread() -> None:
    torch.set_num_threads(1)  # B is at most a few thousand rows: one thread per process is fastest


def _evaluate_task(task: list[pathlib.Path], trajectories: int | None) -> None:
    for outcome in evaluate_runs_of_one_datamodule(task, trajectories):  # a task is one data module's (``_tasks``)
        _OUTCOMES.put(outcome)


def _row(run_dir: pathlib.Path, results: dict, rollouts: dict | None, status: str) -> dict:
    mean = (rollouts or {}).get("mean") or {}
    return {
        "run": _shown(run_dir),
        "model": Run(path=run_dir, results=results).model,
        "tracking_rms_mm": mean.get("tracking_rms_mm"),
        "penetration_max_mm": mean.get("penetration_max_mm"),
        "diverged_fraction": mean.get("diverged_fraction"),
        "status": status,
    }


def _shown(path: pathlib.Path) -> str:
    relative = os.path.relpath(path.resolve())
    return str(path) if relative.startswith("..") else relative


def _print_table(rows: list[dict]) -> None:
    header = ("run", "model", "tracking RMS (mm)", "max penetration (mm)", "diverged fraction", "status")
    lines = [
        (
            r["run"],
            r["model"],
            _number(r["tracking_rms_mm"]),
            _number(r["penetration_max_mm"]),
            _number(r["diverged_fraction"]),
            r["status"],
        )
        for r in rows
    ]
    widths = [max(len(line[i]) for line in [header, *lines]) for i in range(len(header))]
    for line in [header, *lines]:
        cells = [c.rjust(w) if 2 <= i < 5 else c.ljust(w) for i, (c, w) in enumerate(zip(line, widths, strict=True))]
        print("  ".join(cells).rstrip())


def _number(value: float | None) -> str:
    return "—" if value is None else f"{value:.3g}"


def _fail(err: Exception) -> None:
    print(f"error: {err}", file=sys.stderr)
    sys.exit(2)


if __name__ == "__main__":
    main()
