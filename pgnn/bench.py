"""Benchmarks: ``python -m pgnn.bench [--quick]``.

Measures, in one process: pgnn's training throughput (its DataModule, LightningModule,
callbacks and TensorBoard logger, as in a normal run) against a minimal PyTorch loop on
the same data for ``model=pgnn`` and ``model=ffnn``; data generation (control steps per
second and seconds per environment for 1 and 2 workers) against MuJoCo's bare
``mj_step``; the peak memory of a training run; and the wall time of the ``table1`` and
``table2`` sweeps (fixed epochs per job) one job at a time against joblib with 2 jobs; and (section
``ensemble``) K runs trained as one stacked group against one run and the bare loop; and (section
``rollouts``) the closed-loop rollouts of runs one at a time against all of them in lockstep.
Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import datetime
import json
import pathlib
import platform
import sys
import tempfile

import torch

from pgnn.errors import ConfigError


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text}")
    return value


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m pgnn.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny sizes: checks the benchmark runs (CI)")
    parser.add_argument("--env", default="flat_horizontal", help="environment to time (default flat_horizontal)")
    parser.add_argument("--trajectories", type=_positive_int, default=None, help="trajectories per env (default 60)")
    parser.add_argument("--epochs", type=_positive_int, default=None, help="training epochs timed (default 3)")
    parser.add_argument("--steps", type=_positive_int, default=None, help="mj_step calls timed (default 20000)")
    parser.add_argument("--workers", type=_positive_int, nargs="+", default=[1, 2], help="generation workers")
    parser.add_argument("--sweep-epochs", type=_positive_int, default=None, help="epochs per sweep job (default 3)")
    parser.add_argument("--sweep-jobs", type=_positive_int, default=2, help="joblib jobs of the parallel sweep")
    parser.add_argument(
        "--experiments",
        nargs="+",
        default=None,
        help="sweeps timed (default table1 table2; --quick: table2 flat_to_incline seed 0)",
    )
    parser.add_argument(
        "--members",
        type=_positive_int,
        nargs="+",
        default=None,
        help="group sizes of the ensemble section (default 6 18 72; --quick: 3)",
    )
    parser.add_argument(
        "--skip", choices=("training", "generation", "memory", "sweep", "ensemble", "rollouts"), nargs="*", default=[]
    )
    parser.add_argument("--out", type=pathlib.Path, default=None, help="JSON file (default outputs/bench/...)")
    parser.add_argument("--data-dir", type=pathlib.Path, default=None, help="dataset cache for the training part")
    return parser.parse_args(argv)


def run(args: argparse.Namespace) -> dict:
    from pgnn.benchmarks import ensemble, generation, sweep, training

    sizes = _sizes(args)
    trajectories, period, epochs = sizes["trajectories"], sizes["period_s"], sizes["epochs"]
    steps = args.steps or (2000 if args.quick else 20000)
    env_override = [f"env.n_trajectories={trajectories}", f"env.period_s={period}"]
    data_dir = args.data_dir or pathlib.Path("outputs/datasets")
    train_overrides = _train_overrides(args, data_dir, trajectories=trajectories, period=period)
    experiments = args.experiments or (["table2"] if args.quick else ["table1", "table2"])
    sweep_overrides = _sweep_overrides(args, data_dir, sizes)
    result: dict = {
        "when": datetime.datetime.now().isoformat(timespec="seconds"),
        "machine": {"python": platform.python_version(), "torch": torch.__version__, "cpu": platform.processor()},
        "sizes": sizes,
    }
    if "training" not in args.skip:
        with tempfile.TemporaryDirectory(prefix="pgnn-bench-") as tmp:
            result["training"] = training.compare(train_overrides, epochs=epochs, output_dir=pathlib.Path(tmp))
    if "ensemble" not in args.skip:
        members = tuple(args.members or ((3,) if args.quick else ensemble.SIZES))
        result["sizes"]["members"] = list(members)
        with tempfile.TemporaryDirectory(prefix="pgnn-bench-ensemble-") as tmp:
            result["ensemble"] = ensemble.compare(
                train_overrides, epochs=epochs, sizes=members, output_dir=pathlib.Path(tmp)
            )
    if "rollouts" not in args.skip:
        result["rollouts"] = _rollouts(args, train_overrides)
    if "memory" not in args.skip:
        result["peak_memory_mb"] = training.peak_memory_mb([*train_overrides, "trainer.max_epochs=1"])
    if "generation" not in args.skip:
        env_cfg = generation.compose_env(args.env, env_override)
        result["generation"] = {
            "mj_step_per_s": generation.mj_step_rate(env_cfg, steps=steps),
            **{f"workers_{w}": generation.generation_rate(env_cfg, workers=w) for w in args.workers},
        }
    if "sweep" not in args.skip:
        with tempfile.TemporaryDirectory(prefix="pgnn-bench-sweep-") as tmp:
            result["sweep"] = sweep.compare(
                experiments, sweep_overrides, jobs=args.sweep_jobs, output_dir=pathlib.Path(tmp)
            )
    return result


def _rollouts(args: argparse.Namespace, train_overrides: list[str]) -> dict:
    """The ``rollouts`` section: runs x trajectories one run at a time and in lockstep (``benchmarks.rollouts``)."""
    from pgnn.benchmarks import rollouts

    size = rollouts.QUICK if args.quick else rollouts.FULL
    with tempfile.TemporaryDirectory(prefix="pgnn-bench-rollouts-") as tmp:
        return rollouts.compare(train_overrides, **size, output_dir=pathlib.Path(tmp))


def _sizes(args: argparse.Namespace) -> dict:
    """What is timed, as the result's ``sizes`` records it: the env, its trajectories and period, the epochs."""
    return {
        "env": args.env,
        "trajectories": args.trajectories or (6 if args.quick else 60),
        "period_s": 1 if args.quick else 10,
        "epochs": args.epochs or (1 if args.quick else 3),
        "sweep_epochs": args.sweep_epochs or (1 if args.quick else 3),
    }


def _train_overrides(args: argparse.Namespace, data_dir: pathlib.Path, *, trajectories: int, period: int) -> list[str]:
    """The ``train`` overrides of the training, ensemble and memory sections: the env's scenario, resized."""
    scenario = {"flat_horizontal": "flat", "incline_horizontal": "incline"}.get(args.env)
    if scenario is None:
        raise ConfigError(f"--env {args.env!r} is invalid: allowed flat_horizontal or incline_horizontal")
    return [
        f"scenario={scenario}",
        f"scenario.envs.{args.env}.n_trajectories={trajectories}",
        f"scenario.envs.{args.env}.period_s={period}",
        f"paths.data_dir={data_dir}",
    ]


def _sweep_overrides(args: argparse.Namespace, data_dir: pathlib.Path, sizes: dict) -> list[str]:
    """The overrides of the timed sweeps: fixed epochs per job; ``--quick``: one tiny scenario and one seed."""
    overrides = [
        f"trainer.max_epochs={sizes['sweep_epochs']}",
        "callbacks.early_stopping=null",
        f"paths.data_dir={data_dir.resolve()}",
    ]
    if args.quick:  # one scenario (the CLI cannot resize a swept scenario's envs), tiny data, one seed
        overrides.append("scenario=flat_to_incline")
        for env in ("flat_horizontal", "incline_horizontal"):
            overrides += [
                f"scenario.envs.{env}.n_trajectories={sizes['trajectories']}",
                f"scenario.envs.{env}.period_s={sizes['period_s']}",
            ]
        # The sweep section times launchers, not the step: on tiny data each job's compile would be most of
        # the work (the --quick check in tests shrinks its work, not its timeout).
        overrides += ["seed=0", "trainer.compile=false"]
    else:  # the paper's 3 seeds (the experiments default to 10): the sizes the README's figures were measured at
        overrides.append("seed=0,1,2")
    return overrides


def format_table(result: dict) -> str:
    lines = []
    if "training" in result:
        lines += [
            "training (samples/s, batch 16, 1 thread)",
            f"{'model':8} {'compiled':>10} {'eager':>10} {'bare loop':>10} {'comp/bare':>9} {'eager/bare':>10}"
            f" {'compile s':>9}",
        ]
        for model, row in result["training"].items():
            lines.append(
                f"{model:8} {row['compiled_samples_per_s']:10.0f} {row['eager_samples_per_s']:10.0f}"
                f" {row['bare_samples_per_s']:10.0f} {row['compiled_vs_bare']:9.2f} {row['eager_vs_bare']:10.3f}"
                f" {row['compile_s'] or float('nan'):9.1f}"
            )
            if row["training_step"] != "compiled":
                lines.append(f"  {model}: the compiled step fell back to eager: {row['fallback_reason']}")
    if "ensemble" in result:
        ens = result["ensemble"]
        lines += [
            "",
            "members trained as one group (member-samples/s, PGNN, batch 16, 1 thread)",
            f"  bare eager loop {ens['bare_eager_samples_per_s']:10.0f}",
            f"  one run, uncompiled {ens['single_eager_samples_per_s']:10.0f}"
            f"  ({ens['single_eager_ratio_vs_bare']:.2f}x bare)",
        ]
        for k, row in ens["runs"].items():
            label = "one run, compiled" if k == "1" else f"K = {k} members"
            lines.append(f"  {label:19} {row['member_samples_per_s']:10.0f}  ({row['ratio_vs_bare']:.2f}x bare)")
            if row["training_step"] != "compiled":
                lines.append(f"    (uncompiled: {row['fallback_reason']})")
    if "rollouts" in result:
        ro = result["rollouts"]
        lines += [
            "",
            f"rollouts of {ro['runs']} runs x {ro['trajectories']} test trajectories (runs/s, 1 thread)",
            f"  one run at a time {ro['single_runs_per_s']:8.3f}  in lockstep {ro['lockstep_runs_per_s']:8.3f}"
            f"  speed-up {ro['speedup']:.2f}x  (largest relative difference {ro['max_relative_difference']:.1e})",
        ]
    if "peak_memory_mb" in result:
        lines.append(f"peak memory of a training run: {result['peak_memory_mb']:.0f} MB")
    if "generation" in result:
        gen = result["generation"]
        lines += ["", f"generation of {result['sizes']['env']} ({result['sizes']['trajectories']} trajectories)"]
        lines.append(f"  MuJoCo mj_step alone: {gen['mj_step_per_s']:.0f} steps/s")
        for key, row in gen.items():
            if key.startswith("workers_"):
                rate = row["control_steps_per_s"]
                lines.append(f"  {key.replace('_', ' = ')}: {row['seconds']:.2f} s, {rate:.0f} control steps/s")
    if "sweep" in result:
        sw = result["sweep"]
        epochs = result["sizes"]["sweep_epochs"]
        lines += ["", f"sweeps ({epochs} epochs per job): sequential vs joblib {sw['jobs']} jobs (wall s)"]
        for name, row in sw["experiments"].items():
            lines.append(f"  {name:10} {row['runs']:3d} runs {row['sequential_s']:9.1f} {row['parallel_s']:9.1f}")
        lines.append(
            f"  {'total':10} {sw['runs']:3d} runs {sw['sequential_s']:9.1f} {sw['parallel_s']:9.1f}"
            f"  speed-up {sw['speedup']:.2f}x"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    try:
        result = run(args)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    out = args.out or pathlib.Path("outputs/bench") / f"bench-{datetime.datetime.now():%Y-%m-%d_%H-%M-%S}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(format_table(result))
    print(out)


if __name__ == "__main__":
    main()
