"""Training throughput: pgnn's real training path against a minimal hand-written PyTorch loop.

All run in this process, one torch thread, on the same training tensors (the data module's),
the same network, optimiser, batch size and loss arithmetic. pgnn's path runs twice: with its
compiled step (``trainer.compile=true``, the default) and with the eager step
(``trainer.compile=false``); their samples per second against the bare eager loop's are what
the compiled step gains and what pgnn's framework costs.
"""

from __future__ import annotations

import pathlib
import resource
import statistics
import subprocess
import sys
import tempfile
import time

import hydra
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig

from pgnn.benchmarks import CONF
from pgnn.modules import losses


def compose_train(*overrides: str):
    """The ``train`` config as the CLI would compose it, with ``hydra`` resolved for a plain call."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF)):
        cfg = compose(config_name="train", overrides=list(overrides), return_hydra_config=True)
    HydraConfig.instance().set_config(cfg)
    return cfg


def pgnn_path(cfg) -> dict:
    """Train with ``pgnn.training.train`` exactly as a run does; samples/s of its training batches and its step."""
    from pgnn.training import train

    results, _ = train(cfg)
    return {"epoch_rates": results["throughput_per_epoch"], "training_step": results["training_step"]}


def bare_loop(cfg, *, epochs: int) -> dict[str, float]:
    """The same arithmetic written directly: shuffled in-memory slices, forward, loss, backward, Adam step."""
    from pgnn.training import build_datamodule

    torch.set_num_threads(int(cfg.torch_threads))
    datamodule = build_datamodule(cfg)
    datamodule.setup("fit")
    data = datamodule.parts["train"]
    normaliser = datamodule.normaliser
    torch.manual_seed(int(cfg.seed))
    net = hydra.utils.instantiate(cfg.model.net)
    optimiser = hydra.utils.instantiate(cfg.model.optimizer)(net.parameters())
    use_penalty, lam = bool(cfg.model.use_penalty), float(cfg.lambda_schedule.get("value", 50.0))
    batch, n = int(cfg.data.batch_size), data["x"].shape[0]
    rates = []
    for epoch in range(epochs):
        started = time.perf_counter()
        perm = torch.randperm(n, generator=torch.Generator().manual_seed(epoch))
        shuffled = {k: v.index_select(0, perm) for k, v in data.items()}
        for start in range(0, n, batch):
            b = {k: v[start : start + batch] for k, v in shuffled.items()}
            pred = net(b["x"])
            loss = losses.mse(pred, b["y"])
            if use_penalty:
                loss = loss + lam * losses.impenetrability(
                    qdd=normaliser.denormalise_y(pred), u=b["u"], jc=b["jc"], phi=b["phi"]
                )
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
        rates.append(n / (time.perf_counter() - started))
    return {"epoch_rates": rates}


def peak_memory_mb(overrides: list[str]) -> float:
    """Peak resident memory (MB) of a real ``python -m pgnn.train`` process with these overrides."""
    with tempfile.TemporaryDirectory(prefix="pgnn-bench-mem-") as tmp:
        before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        subprocess.run(
            [sys.executable, "-m", "pgnn.train", *overrides, f"paths.output_dir={tmp}"],
            check=True,
            capture_output=True,
        )
        after = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return max(after, before) / 1024.0


def _steady_rate(epoch_rates: list[float]) -> float:
    """Median samples/s of a pgnn run's epochs, the first (one-time costs) left out when there are more."""
    return statistics.median(epoch_rates[1:] or epoch_rates)


def compare(overrides: list[str], *, epochs: int, output_dir: pathlib.Path) -> dict[str, dict]:
    """pgnn compiled, pgnn eager and the bare loop for ``model=pgnn`` and ``model=ffnn``: median samples/s.

    The bare loop runs before and after pgnn's two paths, so drift of the machine's speed
    during the measurement affects all sides alike; medians discard outlier epochs. pgnn's
    first epoch holds its one-time costs (the compilation above all, reported as ``compile_s``:
    the first call's tracing and compiling, or loading the cached graph), so with more than one
    epoch it is left out of pgnn's medians. ``training_step`` names the step that really ran
    (``eager`` where compiling fell back, with the reason).
    """
    table = {}
    for model in ("pgnn", "ffnn"):
        common = [*overrides, f"model={model}", f"trainer.max_epochs={epochs}", "callbacks.early_stopping=null"]
        before = bare_loop(compose_train(*common), epochs=epochs)["epoch_rates"]
        eager, compiled = (
            pgnn_path(compose_train(*common, f"trainer.compile={flag}", f"output_dir={output_dir / model / step}"))
            for step, flag in (("eager", "false"), ("compiled", "true"))
        )
        after = bare_loop(compose_train(*common), epochs=epochs)["epoch_rates"]
        bare = statistics.median(before + after)
        eager_rate, compiled_rate = _steady_rate(eager["epoch_rates"]), _steady_rate(compiled["epoch_rates"])
        table[model] = {
            "compiled_samples_per_s": compiled_rate,
            "eager_samples_per_s": eager_rate,
            "bare_samples_per_s": bare,
            "compiled_vs_bare": compiled_rate / bare,
            "eager_vs_bare": eager_rate / bare,
            "compiled_vs_eager": compiled_rate / eager_rate,
            "training_step": compiled["training_step"]["kind"],
            "fallback_reason": compiled["training_step"]["fallback_reason"],
            "compile_s": compiled["training_step"]["compile_s"],
        }
    return table
