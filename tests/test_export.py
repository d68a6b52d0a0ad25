"""``python -m pgnn.export``: a real (tiny) trained model, exported and run where pgnn is not imported, on the
datasets' own float64 arrays."""

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest
import torch
from helpers.configs import run
from helpers.processes import HANG_GUARD_S

import pgnn.export as export_mod
from pgnn.modules.dynamics_module import DynamicsModule

ENV = "flat_horizontal"
FIELDS = ("q", "qd", "tau", "u", "phi")
# Absolute, in rad/s^2: float32 rounding differences between torch and another runtime (kernel
# order, fused Gemm) scale with the size of the output, not with each entry, and many entries of q̈
# are near 0, where a relative tolerance means nothing. The reference's largest |q̈| is checked to be
# large enough that 1e-5 is a few float32 ulps of it, not a trivial bound.
ATOL = 1e-5
ORT_TYPES = {"float64": "double", "float32": "float"}  # numpy's dtype name -> onnxruntime's element type

# Runs in a fresh interpreter: pgnn (and, for ONNX, torch) cannot be imported there at all, and
# neither may be in sys.modules at the end. argv: model file, npz of input batches, npz to write.
RUNNER = r"""
import json, sys
BLOCKED = set(sys.argv[4].split(","))
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"{name} must not be needed to run an exported model")
sys.meta_path.insert(0, Block())
import numpy as np
model, batches, out, fmt = sys.argv[1], np.load(sys.argv[2]), sys.argv[3], sys.argv[5]
names = ["q", "qd", "tau", "u", "phi"]
results, info = {}, {}
if fmt == "onnx":
    import onnxruntime as ort
    sess = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
    info["inputs"] = [[i.name, i.shape, i.type] for i in sess.get_inputs()]
    info["outputs"] = [[o.name, o.shape, o.type] for o in sess.get_outputs()]
    for b in sorted({k.split("/")[0] for k in batches.files}):
        results[b] = sess.run(["qdd"], {n: batches[f"{b}/{n}"] for n in names})[0]
else:
    import torch
    m = torch.jit.load(model)
    for b in sorted({k.split("/")[0] for k in batches.files}):
        with torch.no_grad():
            results[b] = m(*[torch.from_numpy(batches[f"{b}/{n}"]) for n in names]).numpy()
info["modules"] = sorted(m for m in BLOCKED if m in sys.modules)
np.savez(out, **results)
print(json.dumps(info))
"""


@pytest.fixture(scope="module")
def trained(tmp_path_factory, data_dir):
    """A real run through ``train(cfg)``: (results, datamodule)."""
    out = tmp_path_factory.mktemp("export_run")
    # the tiny env (10 one-second trajectories), one epoch: 7 train, 2 val, 1 test trajectory (100 samples)
    results, objects = run(out, data_dir, "trainer.max_epochs=1", "seed=0")
    return results, objects["datamodule"]


@pytest.fixture(scope="module")
def exported(trained, tmp_path_factory):
    """Both formats written by the real CLI (two processes at once): format -> model file."""
    results, _ = trained
    out = tmp_path_factory.mktemp("exported")
    paths = {"onnx": out / "model.onnx", "torchscript": out / "model.torchscript.pt"}
    procs = {
        fmt: subprocess.Popen(
            [sys.executable, "-m", "pgnn.export", results["checkpoint"], "--format", fmt, "--out", str(path)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for fmt, path in paths.items()
    }
    for fmt, proc in procs.items():
        stdout, stderr = proc.communicate(timeout=HANG_GUARD_S)
        assert proc.returncode == 0, stderr
        assert stdout.split() == [str(paths[fmt]), str(paths[fmt]) + ".json"]
        assert stderr == "", stderr  # deprecation notices and exporter chatter are handled, nothing leaks
    return paths


@pytest.fixture(scope="module")
def batches(trained):
    """Inputs of the test trajectory (free and in contact) and of one contact sample (B = 1); export used B = 2."""
    _, dm = trained
    a = dm.datasets[ENV].arrays
    rows = np.isin(a["traj"], dm.splits[ENV].test)
    assert {a[f].dtype for f in FIELDS} == {np.dtype(np.float64)}  # the datasets' dtype, given as it is
    full = {f: a[f][rows] for f in FIELDS}
    if not (full["phi"] == 0).any():  # the flat env has no free samples: add the same states as free ones
        free = {**full, "u": np.zeros_like(full["u"]), "phi": np.zeros_like(full["phi"])}
        full = {f: np.concatenate([full[f], free[f]]) for f in FIELDS}
    assert set(np.unique(full["phi"])) == {0.0, 1.0}  # free and in-contact samples both compared
    contact = int(np.flatnonzero(full["phi"] == 1)[0])
    return {"test": full, "one": {f: v[contact : contact + 1] for f, v in full.items()}}


def run_fresh(tmp_path, model: pathlib.Path, fmt: str, batches: dict, blocked: str) -> tuple[dict, dict]:
    inputs = tmp_path / "inputs.npz"
    np.savez(inputs, **{f"{b}/{f}": v for b, fields in batches.items() for f, v in fields.items()})
    out = tmp_path / "outputs.npz"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    proc = subprocess.run(
        [sys.executable, "-c", RUNNER, str(model), str(inputs), str(out), blocked, fmt],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
        timeout=HANG_GUARD_S,
    )
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout.splitlines()[-1])
    assert info["modules"] == []  # e.g. "pgnn" not in sys.modules
    with np.load(out) as outputs:
        return {b: outputs[b] for b in outputs.files}, info


def reference(results: dict, fields: dict) -> np.ndarray:
    model = DynamicsModule.load(results["checkpoint"])
    return model.predict(**{f: torch.from_numpy(v) for f, v in fields.items()}).numpy()


@pytest.mark.parametrize("fmt, blocked", [("onnx", "pgnn,torch"), ("torchscript", "pgnn")])
def test_exported_model_matches_predict_without_pgnn(trained, exported, batches, tmp_path, fmt, blocked):
    results, _ = trained
    outputs, info = run_fresh(tmp_path, exported[fmt], fmt, batches, blocked)
    for name, fields in batches.items():
        ref = reference(results, fields)
        assert outputs[name].shape == ref.shape == (len(fields["q"]), 7)
        assert outputs[name].dtype == np.float64  # float64 in, float64 out
        np.testing.assert_allclose(outputs[name], ref, rtol=0, atol=ATOL, err_msg=f"{fmt}, batch {name}")
    assert np.abs(reference(results, batches["test"])).max() > 0.1
    if fmt == "onnx":  # onnxruntime's view of the graph: what the sidecar says, the batch symbolic
        sidecar = json.loads(export_mod.sidecar_path(exported[fmt]).read_text())
        said = [(t["name"], t["shape"], f"tensor({ORT_TYPES[t['dtype']]})") for t in sidecar["inputs"]]
        assert [tuple(i) for i in info["inputs"]] == said
        assert [tuple(o) for o in info["outputs"]] == [
            (o["name"], o["shape"], "tensor(double)") for o in sidecar["outputs"]
        ]
        assert all(isinstance(s[0], str) for _, s, _ in info["inputs"] + info["outputs"])


def test_onnx_graph_has_the_sidecars_dimension_names_and_dtypes(exported):
    """Each input and output of the .onnx file, read with onnx: its dim_param / dim_value and type are the sidecar's."""
    import onnx  # the export extra (dev includes it)

    graph = onnx.load(str(exported["onnx"])).graph
    written = [
        (v.name, [d.dim_param or d.dim_value for d in v.type.tensor_type.shape.dim], v.type.tensor_type.elem_type)
        for v in [*graph.input, *graph.output]
    ]
    sidecar = json.loads(export_mod.sidecar_path(exported["onnx"]).read_text())
    described = [
        (t["name"], t["shape"], onnx.helper.np_dtype_to_tensor_dtype(np.dtype(t["dtype"])))
        for t in [*sidecar["inputs"], *sidecar["outputs"]]
    ]
    assert written == described
    assert all(isinstance(shape[0], str) and shape[0] for _, shape, _ in written)  # symbolic, named
    assert len({shape[0] for _, shape, _ in written}) == 1  # one batch dimension shared by all
    torchscript = json.loads(export_mod.sidecar_path(exported["torchscript"]).read_text())
    assert torchscript["inputs"] == sidecar["inputs"] and torchscript["outputs"] == sidecar["outputs"]


@pytest.mark.parametrize("fmt", ["onnx", "torchscript"])
def test_sidecar_describes_the_model_and_its_data(trained, exported, fmt):
    results, _ = trained
    sidecar = json.loads(export_mod.sidecar_path(exported[fmt]).read_text())
    assert sidecar["format"] == fmt and sidecar["file"] == exported[fmt].name
    batch = sidecar["inputs"][0]["shape"][0]  # its name is the graph's (test_onnx_graph_has_the_sidecars_...)
    assert [(i["name"], i["shape"], i["dtype"], i["units"]) for i in sidecar["inputs"]] == [
        ("q", [batch, 7], "float64", "rad"),
        ("qd", [batch, 7], "float64", "rad/s"),
        ("tau", [batch, 7], "float64", "N m"),
        ("u", [batch, 3], "float64", "1"),
        ("phi", [batch], "float64", "1"),
    ]
    assert [(o["name"], o["shape"], o["dtype"], o["units"]) for o in sidecar["outputs"]] == [
        ("qdd", [batch, 7], "float64", "rad/s^2")
    ]
    assert sidecar["compute_dtype"] == "float32" and sidecar["sidecar_version"] == 2
    assert sidecar["source_checkpoint"] == str(pathlib.Path(results["checkpoint"]).resolve())
    assert sidecar["model_name"] == results["model"] == "pgnn"
    assert sidecar["dataset_hashes"] == {ENV: results["dataset_hashes"][ENV]}
    assert sidecar["torch_version"] == torch.__version__ and sidecar["pgnn_version"]
    assert sidecar["onnx_opset"] == (export_mod.ONNX_OPSET if fmt == "onnx" else None)


def test_checkpoint_without_provenance_gives_nulls(trained, tmp_path):
    """Checkpoints written before ``dataset_hashes`` was kept, outside a run directory."""
    results, _ = trained
    ckpt = torch.load(results["checkpoint"], map_location="cpu", weights_only=False)
    del ckpt["hyper_parameters"]["dataset_hashes"]
    old = tmp_path / "old.ckpt"
    torch.save(ckpt, old)
    out = export_mod.export(old, fmt="torchscript")
    assert out == tmp_path / "old.torchscript.pt" and out.is_file()
    sidecar = json.loads(export_mod.sidecar_path(out).read_text())
    assert sidecar["dataset_hashes"] is None and sidecar["model_name"] is None


def test_missing_checkpoint_exits_2_with_one_line(tmp_path):
    missing = tmp_path / "nope.ckpt"
    proc = subprocess.run(
        [sys.executable, "-m", "pgnn.export", str(missing), "--format", "onnx"], capture_output=True, text=True
    )
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.splitlines() == [f"error: checkpoint {str(missing)!r} does not exist"]


@pytest.mark.parametrize("case", ["corrupt", "format", "unwritable"])
def test_user_errors_exit_2_with_one_line(trained, tmp_path, capsys, case):
    results, _ = trained
    corrupt = tmp_path / "corrupt.ckpt"
    corrupt.write_bytes(b"not a checkpoint")
    argv, expected = {
        "corrupt": ([str(corrupt), "--format", "onnx"], "cannot be read"),
        "format": ([results["checkpoint"], "--format", "tflite"], "invalid choice: 'tflite'"),
        "unwritable": (
            [results["checkpoint"], "--format", "torchscript", "--out", str(tmp_path / "no" / "dir" / "m.pt")],
            "cannot be written",
        ),
    }[case]
    with pytest.raises(SystemExit) as exit_info:
        export_mod.main(argv)
    assert exit_info.value.code == 2
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and expected in lines[0], captured.err
    assert list(tmp_path.iterdir()) == [corrupt]  # nothing half-written is left behind


def test_onnx_without_the_export_extra_says_how_to_install(trained, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "onnxscript", None)  # as if not installed
    with pytest.raises(SystemExit) as exit_info:
        export_mod.main([trained[0]["checkpoint"], "--format", "onnx", "--out", str(tmp_path / "m.onnx")])
    assert exit_info.value.code == 2
    assert capsys.readouterr().err.splitlines() == [
        "error: --format onnx needs the export extra (onnxscript is missing): pip install 'pgnn[export]'"
    ]
    assert list(tmp_path.iterdir()) == []
