"""Real (tiny) training runs through ``train(cfg)`` and ``python -m pgnn.train``."""

import json
import os
import subprocess
import sys

import pytest
import torch
from helpers.configs import TINY_ENV, compose_train, run
from helpers.processes import HANG_GUARD_S
from hydra.errors import ConfigCompositionException, MissingConfigException
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from pgnn.errors import ConfigError, NonFiniteLossError
from pgnn.modules import losses
from pgnn.modules.dynamics_module import DynamicsModule


@pytest.fixture(scope="module")
def pgnn_run(tmp_path_factory, data_dir):
    out = tmp_path_factory.mktemp("pgnn_run")
    results, objects = run(out, data_dir, "seed=0")
    return out, results, objects


def test_run_writes_results_tensorboard_and_figure(pgnn_run):
    out, results, _ = pgnn_run
    on_disk = json.loads((out / "results.json").read_text())
    assert on_disk == results
    assert results["status"] == "ok" and results["scenario"] == "flat" and results["model"] == "pgnn"
    assert results["lambda_schedule"]["name"] == "constant" and results["lambda_schedule"]["value"] == 50.0
    assert results["seed"] == 0 and results["epochs_run"] == 2 and results["best_epoch"] in (0, 1)
    assert set(results["dataset_hashes"]) == {"flat_horizontal"}
    assert results["n_samples"] == {"train": 700, "val": 200, "test": 100}
    assert results["throughput_samples_per_s"] > 0 and results["wall_time_s"] > 0
    test = results["test"]
    for key in ("mse", "mse_pooled", "mse_contact", "violation_rate", "violation_mean", "violation_rate_true"):
        assert key in test
    assert len(test["mse_per_joint"]) == 7 and test["n_trajectories"] == 1
    assert test["mse"] == pytest.approx(test["mse_pooled"])  # a single test trajectory
    assert 0.0 <= test["violation_rate"] <= 1.0 and test["violation_mean"] >= 0.0
    assert (out / "test_trajectory.png").is_file()
    events = list((out / "tensorboard").glob("events.out.tfevents.*"))
    assert events
    tags = set()
    for event_file in events:
        acc = EventAccumulator(str(event_file))
        acc.Reload()
        tags |= set(acc.Tags()["scalars"]) | set(acc.Tags()["images"])
    for tag in ("train/mse", "train/l_imp", "train/loss", "train/lambda", "val/mse", "val/violation_rate", "test/qdd"):
        assert tag in tags, tags


def test_same_seed_gives_identical_metrics(pgnn_run, tmp_path, data_dir):
    _, first, _ = pgnn_run
    again, _ = run(tmp_path / "again", data_dir, "seed=0")
    assert again["test"] == first["test"] and again["best_val_mse"] == first["best_val_mse"]
    other, _ = run(tmp_path / "other", data_dir, "seed=1")
    assert other["test"]["mse"] != first["test"]["mse"]


def test_checkpoint_is_usable_alone_in_physical_units(pgnn_run):
    _, results, objects = pgnn_run
    model = DynamicsModule.load(results["checkpoint"])
    dm = objects["datamodule"]
    test_rows = dm.parts["test"]
    a = dm.datasets["flat_horizontal"].arrays
    mask = torch.from_numpy(a["traj"]).long() == int(test_rows["traj"][0] % 1_000_000)
    fields = {k: torch.from_numpy(a[k][mask.numpy()]).float() for k in ("q", "qd", "tau", "u", "phi")}
    qdd = model.predict(**fields)
    assert qdd.shape == (100, 7)
    torch.testing.assert_close(qdd, objects["module"].test_outputs[0]["qdd_pred"], rtol=1e-4, atol=1e-3)


def test_ffnn_never_computes_the_penalty(tmp_path, data_dir, monkeypatch):
    def forbidden(*args, **kwargs):
        raise AssertionError("the FFNN must not evaluate the penalty")

    monkeypatch.setattr(losses, "impenetrability", forbidden)
    monkeypatch.setattr(losses, "contact_penalty", forbidden)
    results, _ = run(tmp_path, data_dir, "model=ffnn")
    assert results["model"] == "ffnn" and results["penalty"]["used"] is False
    assert results["test"]["violation_rate"] is not None  # still measured at test time


def test_pgnn_does_compute_the_penalty(tmp_path, data_dir, monkeypatch):
    calls = []
    real = losses.contact_penalty
    monkeypatch.setattr(losses, "contact_penalty", lambda *a, **kw: calls.append(1) or real(*a, **kw))
    run(tmp_path, data_dir, "trainer.max_epochs=1", "trainer.compile=false")  # uncompiled: every call is Python's
    assert len(calls) == 44  # one per training batch: ceil(700 / 16)


def test_resume_from_last_checkpoint_matches_uninterrupted_run(tmp_path, data_dir):
    straight, _ = run(tmp_path / "straight", data_dir, "trainer.max_epochs=3", "lambda_schedule=warm")
    run(tmp_path / "part", data_dir, "trainer.max_epochs=1", "lambda_schedule=warm")
    last = tmp_path / "part" / "checkpoints" / "last.ckpt"
    resumed, objects = run(
        tmp_path / "resumed", data_dir, "trainer.max_epochs=3", "lambda_schedule=warm", f"resume={last}"
    )
    assert resumed["resumed_from"] == str(last) and resumed["epochs_run"] == 3
    assert objects["module"].lambdas() == [pytest.approx(500 * 0.9**2)]  # the schedule continued at epoch 2
    assert resumed["test"] == straight["test"]


@pytest.mark.parametrize(
    "override, key",
    [
        ("lambda_schedule.value=-1", "lambda_schedule.value"),
        ("callbacks.early_stopping.patience=-1", "callbacks.early_stopping.patience"),
        ("data.batch_size=0", "data.batch_size"),
        ("scenario.envs.flat_horizontal.n_trajectories=3", "empty test set"),
        ("data.val_fraction=0", "empty val set"),
        ("model.loss.penalty=l1", "model.loss.penalty"),
        ("trainer.max_epochs=0", "trainer.max_epochs"),
    ],
)
def test_bad_config_fails_before_training(tmp_path, override, key):
    data = tmp_path / "no_data_needed"
    with pytest.raises(ConfigError, match=key):
        run(tmp_path / "out", data, override)
    assert not data.exists()  # nothing was generated
    assert not (tmp_path / "out" / "results.json").exists()


@pytest.mark.parametrize("override", ["scenario=moon", "model=transformer", "lambda_schedule=lukewarm"])
def test_unknown_group_choice_lists_the_options(override):
    with pytest.raises((ConfigCompositionException, MissingConfigException), match="Available options"):
        compose_train(override)


def test_non_finite_loss_stops_with_epoch_and_step(tmp_path, data_dir, monkeypatch):
    monkeypatch.setattr(losses, "mse", lambda pred, target: (pred * float("nan")).mean())
    with pytest.raises(NonFiniteLossError, match=r"epoch 0, step 0"):
        run(tmp_path, data_dir)
    assert not (tmp_path / "results.json").exists()


def _python_m(args, tmp_path, data_dir):
    env = dict(os.environ)  # conftest points MENAGERIE_ROOT at the offline Menagerie
    return subprocess.run(
        [sys.executable, "-m", "pgnn.train", *args],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=HANG_GUARD_S,
    )


def test_bad_config_on_the_command_line_is_one_message(tmp_path, data_dir):
    proc = _python_m(["data.batch_size=0", f"paths.output_dir={tmp_path}"], tmp_path, data_dir)
    assert proc.returncode == 2
    assert "data.batch_size = 0 is invalid" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.slow  # a real multirun
def test_multirun_of_two_jobs(tmp_path, data_dir):
    args = ["-m", "seed=0,1", f"paths.data_dir={data_dir}", f"paths.output_dir={tmp_path}", "trainer.max_epochs=1"]
    proc = _python_m([*args, *TINY_ENV], tmp_path, data_dir)
    assert proc.returncode == 0, proc.stderr[-3000:]
    found = sorted(tmp_path.glob("multirun/*/flat/pgnn/constant/seed*_job*/results.json"))
    assert len(found) == 2, proc.stderr[-3000:]
    seeds = sorted(json.loads(p.read_text())["seed"] for p in found)
    assert seeds == [0, 1]


def test_early_stopping_ends_the_run_and_is_reported(tmp_path, data_dir):
    # lr = 0: the validation MSE never improves, so patience 2 stops after epoch 0 + 2 more
    results, _ = run(
        tmp_path, data_dir, "trainer.max_epochs=10", "callbacks.early_stopping.patience=2", "model.optimizer.lr=0"
    )
    assert results["stopped_early"] is True
    assert results["best_epoch"] == 0 and results["epochs_run"] == 3


def test_tensorboard_hparams_hold_the_runs_settings_and_final_metrics(pgnn_run):
    from tensorboard.plugins.hparams import plugin_data_pb2

    out, results, _ = pgnn_run
    hparams, scalars = {}, {}
    for event_file in (out / "tensorboard").glob("events.out.tfevents.*"):
        acc = EventAccumulator(str(event_file))
        acc.Reload()
        for content in acc.PluginTagToContent("hparams").values():
            data = plugin_data_pb2.HParamsPluginData.FromString(content)
            if data.HasField("session_start_info"):
                hparams.update({k: v for k, v in data.session_start_info.hparams.items()})
        for tag in acc.Tags()["scalars"]:
            scalars[tag] = acc.Scalars(tag)[-1].value
    assert hparams["scenario"].string_value == "flat" and hparams["model"].string_value == "pgnn"
    assert hparams["lambda_schedule"].string_value == "constant" and hparams["lambda_imp"].number_value == 50.0
    assert hparams["seed"].number_value == 0 and hparams["regime"].string_value == "smooth"
    assert scalars["hparams/test_mse"] == pytest.approx(results["test"]["mse"], rel=1e-6)
    assert scalars["hparams/test_nmse"] == pytest.approx(results["test"]["nmse"], rel=1e-6)
    assert scalars["hparams/best_val_mse"] == pytest.approx(results["best_val_mse"], rel=1e-6)


def test_the_test_figures_contact_shading_is_what_an_axvspan_per_contact_period_draws():
    """Dithered data chatter in and out of contact (hundreds of periods): the figure draws them as one artist a
    panel, pixel for pixel what matplotlib's ``axvspan`` draws with one patch a period, up to the last sample."""
    import matplotlib.pyplot as plt
    import numpy as np

    from pgnn.callbacks.figures import trajectory_figure

    rng = np.random.default_rng(0)
    t = np.arange(1000) * 0.002
    phi = (rng.random(1000) > 0.4).astype(float)
    phi[-3:] = 1.0  # in contact to the end: the last period ends one sample after t[-1]
    y, pred = rng.normal(size=(1000, 7)), rng.normal(size=(1000, 7))
    starts = [i for i in range(1000) if phi[i] and (i == 0 or not phi[i - 1])]
    stops = [i for i in range(1000) if phi[i] and (i == 999 or not phi[i + 1])]
    assert len(starts) > 200
    pixels = []
    for shaded in (True, False):
        fig = trajectory_figure(t=t, qdd_true=y, qdd_pred=pred, phi=phi if shaded else np.zeros(1000), title="x")
        if not shaded:  # the reference: the same figure unshaded, then one axvspan a period, laid out again
            for ax in fig.axes:
                for a, b in zip(starts, stops, strict=True):
                    ax.axvspan(t[a], t[b] + 0.002, color="tab:orange", alpha=0.15, lw=0)  # under the lines
            fig.tight_layout()
        fig.canvas.draw()
        pixels.append(np.array(fig.canvas.buffer_rgba()))
        plt.close(fig)
    assert np.array_equal(pixels[0], pixels[1])


def test_the_test_figure_is_matplotlibs_own_rendering_in_the_png_and_in_tensorboard(tmp_path):
    import io
    import types

    import matplotlib.pyplot as plt
    import numpy as np
    from lightning.pytorch.loggers import TensorBoardLogger
    from PIL import Image

    from pgnn.callbacks.figures import TestTrajectoryFigure, trajectory_figure

    g = torch.Generator().manual_seed(0)
    t = torch.arange(300) * 0.01
    out = {"t": t, "qdd_true": torch.randn(300, 7, generator=g), "qdd_pred": torch.randn(300, 7, generator=g)}
    out |= {"phi": (torch.sin(3 * t) > 0).float(), "traj": torch.full((300,), 2_000_041)}
    logger = TensorBoardLogger(tmp_path / "tb", name="", version="")
    callback = TestTrajectoryFigure(output_dirs=[tmp_path], loggers=[[logger]])
    # what the callback reads of the trainer and the module: the epoch and the test outputs
    callback.on_test_end(types.SimpleNamespace(current_epoch=3), types.SimpleNamespace(test_outputs=[out]))
    logger.experiment.flush()
    figure = trajectory_figure(
        **{k: out[k].numpy() for k in ("t", "qdd_true", "qdd_pred", "phi")},
        title=("test trajectory 41 (env 2), rad/s²"),
    )
    figure.savefig(tmp_path / "reference.png", dpi=100)  # what the callback wrote before it rendered once
    plt.close(figure)
    reference = np.asarray(Image.open(tmp_path / "reference.png"))
    assert np.array_equal(np.asarray(Image.open(tmp_path / "test_trajectory.png")), reference)
    acc = EventAccumulator(str(next((tmp_path / "tb").glob("events.out.tfevents.*"))))
    acc.Reload()
    [image] = acc.Images("test/qdd")
    assert image.step == 3 and (image.height, image.width) == reference.shape[:2]
    assert np.array_equal(np.asarray(Image.open(io.BytesIO(image.encoded_image_string))), reference[..., :3])
