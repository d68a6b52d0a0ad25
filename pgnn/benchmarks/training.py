"""Training throughput: pgnn's real training path against a minimal hand-written PyTorch loop.

Both run in this process, one torch thread, on the same training tensors (the data
module's), the same network, optimiser, batch size and loss arithmetic; the ratio of
their samples per second is what pgnn's framework costs.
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


def pgnn_path(cfg) -> dict[str, float]:
    """Train with ``pgnn.train.train`` exactly as a run does; samples/s of its training batches."""
    from pgnn.train import train

    results, _ = train(cfg)
    return {"epoch_rates": results["throughput_per_epoch"]}


def bare_loop(cfg, *, epochs: int) -> dict[str, float]:
    """The same arithmetic written directly: shuffled in-memory slices, forward, loss, backward, Adam step."""
    from pgnn.train import build_datamodule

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


def compare(overrides: list[str], *, epochs: int, output_dir: pathlib.Path) -> dict[str, dict]:
    """pgnn vs bare loop for ``model=pgnn`` and ``model=ffnn``: median samples/s over epochs.

    The bare loop runs before and after pgnn's path, so drift of the machine's speed
    during the measurement affects both sides alike; medians discard outlier epochs.
    """
    table = {}
    for model in ("pgnn", "ffnn"):
        common = [
            *overrides,
            f"model={model}",
            f"trainer.max_epochs={epochs}",
            "callbacks.early_stopping=null",
            f"output_dir={output_dir / model}",
        ]
        cfg = compose_train(*common)
        before = bare_loop(cfg, epochs=epochs)["epoch_rates"]
        ours = statistics.median(pgnn_path(cfg)["epoch_rates"])
        bare = statistics.median(before + bare_loop(cfg, epochs=epochs)["epoch_rates"])
        table[model] = {"pgnn_samples_per_s": ours, "bare_samples_per_s": bare, "ratio": ours / bare}
    return table
