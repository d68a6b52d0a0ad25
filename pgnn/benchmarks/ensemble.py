"""Members: aggregate training throughput of K runs trained as one stacked group.

Side by side in one process, on the same data: the bare eager PyTorch loop
(``training.bare_loop``), pgnn's path for one run uncompiled (``trainer.compile=false``) and
compiled (a group of one), and groups of K members (``pgnn.training.train_group``: PGNN runs of
seeds 0 … K-1, compiled). A group's figure is member-samples per second: each member steps
through every training sample once an epoch, so a group of K trains K × (samples/s) of them.
"""

from __future__ import annotations

import pathlib
import statistics

from pgnn.benchmarks.training import _steady_rate, bare_loop, compose_train

SIZES = (6, 18, 72)


def compare(overrides: list[str], *, epochs: int, sizes: tuple[int, ...], output_dir: pathlib.Path) -> dict:
    """``{bare_eager_samples_per_s, single_eager_samples_per_s, runs: {"<K>": {member_samples_per_s, ...}}}``.

    K = 1 is the single compiled run. The bare loop runs before and after the groups (drift of the
    machine's speed affects all sides alike); each group's first epoch (compilation) is left out.
    """
    from pgnn.training import train_group

    common = [*overrides, "model=pgnn", f"trainer.max_epochs={epochs}", "callbacks.early_stopping=null"]
    before = bare_loop(compose_train(*common), epochs=epochs)["epoch_rates"]

    def group(k: int, *flags: str) -> dict:
        where = output_dir / f"k{k}{'-eager' if flags else ''}"
        cfgs = [compose_train(*common, *flags, f"seed={seed}", f"output_dir={where / str(seed)}") for seed in range(k)]
        results = train_group(cfgs)
        failed = [r for r in results if isinstance(r, Exception)]
        if failed:
            raise RuntimeError(f"a member of the benchmark's group of {k} failed: {failed[0]}")
        per_member = _steady_rate(results[0]["throughput_per_epoch"])
        return {
            "member_samples_per_s": per_member * k,
            "training_step": results[0]["training_step"]["kind"],
            "fallback_reason": results[0]["training_step"]["fallback_reason"],
            "compile_s": results[0]["training_step"]["compile_s"],
        }

    eager = group(1, "trainer.compile=false")
    runs = {str(k): group(k) for k in (1, *sizes)}
    after = bare_loop(compose_train(*common), epochs=epochs)["epoch_rates"]
    bare = statistics.median(before + after)
    for row in runs.values():
        row["ratio_vs_bare"] = row["member_samples_per_s"] / bare
    return {
        "bare_eager_samples_per_s": bare,
        "single_eager_samples_per_s": eager["member_samples_per_s"],
        "single_eager_ratio_vs_bare": eager["member_samples_per_s"] / bare,
        "runs": runs,
    }
