"""Export a trained model for use outside pgnn: ``python -m pgnn.export CKPT --format onnx|torchscript [--out PATH]``.

The exported model takes physical inputs ``q, qd, tau: (batch, 7)`` (rad, rad/s, N m), ``u: (batch, 3)``
(unit contact normal), ``phi: (batch,)`` (contact flag 0/1), all float64, and returns ``qdd: (batch, 7)``
in rad/s^2, float64; the normaliser is inside, the batch size is free. float64 is what a controller
holds (MuJoCo's state, numpy's default, the datasets): the model takes it as it is and casts to the
checkpoint's precision (float32 unless trained with ``trainer.precision=64-true``) inside, so no caller
has to cast. A JSON sidecar ``<out>.json`` describes the inputs and output (names, shapes with the
graph's own dimension names, dtypes, units), the source checkpoint, the datasets and the versions.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.metadata
import logging
import os
import pathlib
import sys
import uuid
import warnings
from collections.abc import Iterator
from typing import Any, NoReturn

import torch
from omegaconf import OmegaConf
from torch import Tensor, nn

from pgnn.atomic import write_json_atomic
from pgnn.errors import CheckpointError, ConfigError
from pgnn.modules.dynamics_module import DynamicsModule
from pgnn.modules.normaliser import Normaliser
from pgnn.modules.physical import PhysicalDynamics
from pgnn.run_dir import RunDir

FORMATS = {"onnx": ".onnx", "torchscript": ".torchscript.pt"}  # format -> default file suffix
ONNX_OPSET = 18  # pinned so the file does not change with the torch version; onnxruntime >= 1.18 runs it
SIDECAR_VERSION = 2  # 2: float64 inputs and output (1: float32), the batch dimension named "batch" (1: "B")
BATCH_DIM = "batch"  # the batch dimension's name, in the ONNX graph and in the sidecar
DTYPE = torch.float64  # the exported model's inputs and output
# (name, width or None for (batch,), units, meaning): the exported model's inputs, in order
INPUTS = (
    ("q", "n", "rad", "joint positions"),
    ("qd", "n", "rad/s", "joint velocities"),
    ("tau", "n", "N m", "joint torques"),
    ("u", 3, "1", "unit contact normal (zeros when free)"),
    ("phi", None, "1", "contact flag: 1 in contact, 0 free"),
)
OUTPUT = ("qdd", "n", "rad/s^2", "joint accelerations")
_EXAMPLE_BATCH = 2  # torch.export specialises a dimension of size 0 or 1, so the example batch is >= 2


def export(checkpoint: str | os.PathLike, *, fmt: str, out: str | os.PathLike | None = None) -> pathlib.Path:
    """Write the model of ``checkpoint`` as ``fmt`` to ``out`` and its sidecar to ``<out>.json``.

    Args:
        checkpoint: A pgnn checkpoint (``.ckpt`` written by ``python -m pgnn.train``).
        fmt: ``"onnx"`` or ``"torchscript"``.
        out: The model file; default: the checkpoint's path with the format's suffix.

    Returns:
        The model file written.

    Raises:
        CheckpointError: the checkpoint is missing, corrupt or not a pgnn checkpoint.
        ConfigError: unknown format, the onnx packages are missing, or ``out`` cannot be written.
    """
    if fmt not in FORMATS:
        raise ConfigError(f"--format {fmt!r} is not one of {sorted(FORMATS)}")
    if fmt == "onnx":
        _require_onnx()
    checkpoint = pathlib.Path(checkpoint)
    out = pathlib.Path(out) if out is not None else checkpoint.with_suffix(FORMATS[fmt])
    module = DynamicsModule.load(str(checkpoint))
    if module.projection is not None:  # its projection needs J_c and M⁻¹J_cᵀu, which (q, qd, tau, u, phi) do not give
        raise ConfigError(
            f"checkpoint {str(checkpoint)!r} is a projected model ({module.projection} metric): its prediction needs "
            "J_c and M⁻¹J_cᵀu as inputs, which the exported (q, qd, tau, u, phi) model does not take; not exported"
        )
    if module.structure is not None:  # its prior's terms are MuJoCo's, computed outside the network
        raise ConfigError(
            f"checkpoint {str(checkpoint)!r} is a {module.structure} model on the rigid-body prior: its prediction "
            "needs the prior's q̈ and M⁻¹J_cᵀ at each state (pgnn.sim.prior), which the exported (q, qd, tau, u, phi) "
            "model does not take; not exported. Use it in Python: pgnn.modules.predictors.network_predictor"
        )
    physical = Float64Interface(PhysicalDynamics(module.net, module.normaliser)).eval()
    n = module.normaliser.y_mean.numel()
    if module.normaliser.x_mean.numel() != 3 * n + 4:
        raise CheckpointError(
            f"checkpoint {str(checkpoint)!r} has {module.normaliser.x_mean.numel()} inputs and {n} outputs; "
            f"export needs the (q, qd, tau, u, phi) layout, 3n + 4 = {3 * n + 4} inputs"
        )
    example = _example_inputs(module.normaliser, n)
    with _writing(out) as tmp:
        opset = _export_onnx(physical, example, tmp) if fmt == "onnx" else _export_torchscript(physical, example, tmp)
    sidecar = _sidecar(checkpoint, module, fmt=fmt, out=out, n=n, opset=opset)
    _write_sidecar(sidecar_path(out), sidecar)
    return out


class Float64Interface(nn.Module):
    """``physical`` with float64 inputs and output: it computes in the checkpoint's precision (its normaliser's
    dtype; ``PhysicalDynamics`` casts the concatenated inputs), the exported graph casts in and out.
    """

    def __init__(self, physical: PhysicalDynamics) -> None:
        super().__init__()
        self.physical = physical

    def forward(self, q: Tensor, qd: Tensor, tau: Tensor, u: Tensor, phi: Tensor) -> Tensor:
        return self.physical(q, qd, tau, u, phi).to(torch.float64)


def _assert_close(exported: Tensor, reference: Tensor, physical: Float64Interface) -> None:
    """Equal within the tolerance of the precision the model computes in (float64 output, float32 arithmetic)."""
    dtype = physical.physical.normaliser.x_mean.dtype
    torch.testing.assert_close(exported.to(dtype), reference.to(dtype))


def sidecar_path(out: str | os.PathLike) -> pathlib.Path:
    """The sidecar of the model file ``out``: ``<out>.json``."""
    out = pathlib.Path(out)
    return out.with_name(out.name + ".json")


def _example_inputs(normaliser: Normaliser, n: int) -> tuple[Tensor, ...]:
    """A batch of plausible physical inputs (around the training statistics) to trace and check with."""
    z = torch.randn(_EXAMPLE_BATCH, 3 * n + 4, generator=torch.Generator().manual_seed(0))
    x = (normaliser.x_mean + normaliser.x_std * z).to(DTYPE)  # the example's dtype is the graph's input type
    q, qd, tau, u = x[:, :n], x[:, n : 2 * n], x[:, 2 * n : 3 * n], x[:, 3 * n : 3 * n + 3]
    phi = (torch.arange(_EXAMPLE_BATCH) % 2).to(DTYPE)  # free and in contact
    return q.contiguous(), qd.contiguous(), tau.contiguous(), u.contiguous(), phi


def _require_onnx() -> None:
    """Fail before any work, with the fix, when the packages of the ``export`` extra are missing."""
    try:
        import onnx  # noqa: F401  (the exporter imports onnx and onnxscript lazily)
        import onnxruntime  # noqa: F401  (the exported program is checked in it)
        import onnxscript  # noqa: F401
    except ImportError as err:
        raise ConfigError(
            f"--format onnx needs the export extra ({err.name} is missing): pip install 'pgnn[export]'"
        ) from err


def _export_onnx(physical: Float64Interface, example: tuple[Tensor, ...], path: pathlib.Path) -> int:
    """Write ``physical`` as ONNX to ``path``; returns the opset written."""
    batch = torch.export.Dim(BATCH_DIM, min=1)
    names = [name for name, *_ in INPUTS]
    # All inputs share the batch: one named Dim on q, the others DYNAMIC (torch.export unifies them
    # through the concatenation), so the exporter does not warn about the same name given five times.
    shapes = {name: {0: batch if name == "q" else torch.export.Dim.DYNAMIC} for name in names}
    # dynamo=True (torch.export-based, the default since torch 2.9, needs onnxscript + onnx): the
    # TorchScript-based exporter (dynamo=False) is deprecated and warns that it will be removed.
    # The torchvision-missing notices are about ops this model does not use.
    with _quiet_logger("torch.onnx._internal.exporter._registration"):
        program = torch.onnx.export(
            physical,
            example,
            input_names=names,
            output_names=[OUTPUT[0]],
            dynamic_shapes=shapes,
            opset_version=ONNX_OPSET,
            dynamo=True,
            verbose=False,
        )
    _assert_close(program(*example)[0], physical(*example), physical)  # runs it in onnxruntime
    program.save(str(path), external_data=False)  # weights in the one file: self-contained
    _check_graph_interface(path, n=int(example[0].shape[1]))
    return int(program.model.opset_imports[""])


def _check_graph_interface(path: pathlib.Path, *, n: int) -> None:
    """The written graph's inputs and output are what the sidecar says: names, dimension names, float64."""
    import onnx

    graph = onnx.load(str(path)).graph
    written = [
        (v.name, [d.dim_param or d.dim_value for d in v.type.tensor_type.shape.dim], v.type.tensor_type.elem_type)
        for v in [*graph.input, *graph.output]
    ]
    said = [(t["name"], t["shape"], onnx.TensorProto.DOUBLE) for t in _tensors(n)]
    if written != said:  # torch.onnx named or typed them otherwise: a pgnn bug, not a file to hand out
        raise RuntimeError(f"the exported ONNX graph's interface {written} is not the sidecar's {said}")


def _export_torchscript(physical: Float64Interface, example: tuple[Tensor, ...], path: pathlib.Path) -> None:
    """Write ``physical`` as TorchScript to ``path`` (scripted, not traced)."""
    # torch.jit.script, not trace: scripting compiles the code, so a future model with branches
    # (e.g. on phi) keeps them, where a trace would freeze the path the example took. torch 2.14
    # marks torch.jit as deprecated (FutureWarning, pointing at torch.export); it still works and is
    # what libtorch (C++) loads, so exactly that notice is silenced here, nothing else.
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"`torch\.jit\.\w+` is deprecated", category=FutureWarning)
        scripted = torch.jit.script(physical)
        _assert_close(scripted(*example), physical(*example), physical)
        torch.jit.save(scripted, str(path))


def _tensors(n: int) -> list[dict[str, Any]]:
    """The sidecar's description of the inputs, in order, and the output (last)."""

    def tensor(name: str, width: int | str | None, units: str, meaning: str) -> dict[str, Any]:
        shape = [BATCH_DIM] if width is None else [BATCH_DIM, n if width == "n" else width]
        dtype = str(DTYPE).removeprefix("torch.")
        return {"name": name, "shape": shape, "dtype": dtype, "units": units, "description": meaning}

    return [tensor(*spec) for spec in (*INPUTS, OUTPUT)]


def _sidecar(
    checkpoint: pathlib.Path, module: DynamicsModule, *, fmt: str, out: pathlib.Path, n: int, opset: int | None
) -> dict[str, Any]:
    hashes = module.hparams.get("dataset_hashes")  # None in checkpoints written before it was kept
    *inputs, output = _tensors(n)
    return {
        "sidecar_version": SIDECAR_VERSION,
        "format": fmt,
        "file": out.name,
        "inputs": inputs,
        "outputs": [output],
        "batch": f"dimension {BATCH_DIM!r} is dynamic: any size >= 1",
        # the network's own precision: inputs are cast to it inside the model, the output back to float64
        "compute_dtype": str(module.normaliser.x_mean.dtype).removeprefix("torch."),
        "onnx_opset": opset,
        "source_checkpoint": str(checkpoint.resolve()),
        "model_name": _model_name(checkpoint),
        "dataset_hashes": dict(hashes) if hashes is not None else None,
        "pgnn_version": importlib.metadata.version("pgnn"),
        "torch_version": torch.__version__,
    }


def _model_name(checkpoint: pathlib.Path) -> str | None:
    """``model.name`` of the run that wrote ``checkpoint`` (``<run>/checkpoints/x.ckpt``), if it can be found."""
    run_dir = RunDir.of_checkpoint(checkpoint)
    if run_dir is None:  # not in a run directory: do not guess
        return None
    name = (run_dir.read_results() or {}).get("model")
    if isinstance(name, str):
        return name
    with contextlib.suppress(Exception):  # OmegaConf raises its own errors for a bad YAML file
        name = OmegaConf.select(run_dir.read_config(), "model.name")
        if isinstance(name, str):
            return name
    return None


@contextlib.contextmanager
def _writing(out: pathlib.Path) -> Iterator[pathlib.Path]:
    """A temporary file beside ``out``, renamed to ``out`` when the block succeeds (checked writable first)."""
    tmp = out.with_name(f".{out.name}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        tmp.touch()  # fail before the export, with the reason, when out cannot be written
    except OSError as err:
        raise ConfigError(f"--out {str(out)!r} cannot be written ({err.strerror}); choose a writable path") from err
    try:
        yield tmp
        os.replace(tmp, out)
    except OSError as err:
        raise ConfigError(f"--out {str(out)!r} cannot be written ({err.strerror}); choose a writable path") from err
    finally:
        tmp.unlink(missing_ok=True)


def _write_sidecar(path: pathlib.Path, sidecar: dict[str, Any]) -> None:
    try:
        write_json_atomic(path, sidecar)
    except OSError as err:
        raise ConfigError(f"sidecar {str(path)!r} cannot be written ({err.strerror}); choose a writable --out") from err


@contextlib.contextmanager
def _quiet_logger(name: str) -> Iterator[None]:
    logger = logging.getLogger(name)
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(level)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        print(f"error: {message}", file=sys.stderr)  # one line, like every other user error here
        sys.exit(2)


def main(argv: list[str] | None = None) -> None:
    parser = _Parser(prog="python -m pgnn.export", description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=pathlib.Path, help="a pgnn checkpoint (.ckpt)")
    parser.add_argument("--format", required=True, dest="fmt", choices=sorted(FORMATS), help="what to write")
    parser.add_argument("--out", type=pathlib.Path, default=None, help="model file (default: beside the checkpoint)")
    args = parser.parse_args(argv)
    try:
        out = export(args.checkpoint, fmt=args.fmt, out=args.out)
    except ConfigError as err:  # CheckpointError is one
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    print(out)
    print(sidecar_path(out))


if __name__ == "__main__":
    main()
