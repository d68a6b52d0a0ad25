"""Test-time figure: predicted against true q̈ on one test trajectory, contact periods shaded."""

from __future__ import annotations

import pathlib

import lightning.pytorch as L
import numpy as np


def trajectory_figure(*, t: np.ndarray, qdd_true: np.ndarray, qdd_pred: np.ndarray, phi: np.ndarray, title: str):
    """One panel per joint of ``qdd_true``/``qdd_pred`` (T, n) over ``t`` (T,), shading samples with ``phi`` = 1."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # imported lazily: only the test-time figure needs it
    from matplotlib.collections import PolyCollection

    n = qdd_true.shape[1]
    fig, axes = plt.subplots(n, 1, figsize=(9, 1.6 * n), dpi=100, sharex=True, squeeze=False)
    contact = phi > 0.5
    edges = np.flatnonzero(np.diff(np.concatenate([[0], contact.astype(int), [0]])))
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    spans = [(t[start], t[stop - 1] + dt) for start, stop in zip(edges[::2], edges[1::2], strict=True)]
    boxes = [[(x0, 0), (x0, 1), (x1, 1), (x1, 0)] for x0, x1 in spans]  # x in data, y in axes units
    ends = [(x, 0) for span in spans for x in span]
    for j, ax in enumerate(axes[:, 0]):
        if spans:  # one artist for every contact period (dithered data: hundreds per panel), not one patch each
            shade = PolyCollection(
                boxes, facecolors="tab:orange", alpha=0.15, linewidths=0, transform=ax.get_xaxis_transform()
            )
            ax.add_collection(shade, autolim=False)
            ax.update_datalim(ends, updatey=False)  # as axvspan: x only
        ax.plot(t, qdd_true[:, j], color="k", lw=1.0, label="true")
        ax.plot(t, qdd_pred[:, j], color="tab:blue", lw=1.0, label="predicted")
        ax.set_ylabel(f"q̈{j + 1}")
    axes[0, 0].set_title(title)
    axes[0, 0].legend(loc="upper right", fontsize="small")
    axes[-1, 0].set_xlabel("t [s] (shaded: in contact)")
    fig.tight_layout()
    return fig


class TestTrajectoryFigure(L.Callback):
    """After testing, draws each member's first test trajectory to its TensorBoard (``test/qdd``) and a PNG.

    Each figure is rendered once, and the same pixels go to both (TensorBoard's ``add_figure`` would
    render it again: about a quarter of a member's figure time here, 17.5 -> 13.5 s for 20).

    Args:
        filename: PNG written into each member's directory (None: TensorBoard only).
        output_dirs: Each member's directory.
        loggers: Each member's loggers.
    """

    def __init__(self, *, filename: str | None = "test_trajectory.png", output_dirs=(), loggers=()) -> None:
        self.filename = filename
        self.output_dirs = list(output_dirs)
        self.loggers = list(loggers)

    def on_test_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        import matplotlib.pyplot as plt
        import PIL.Image  # matplotlib's own PNG writer

        for k, out in enumerate(getattr(pl_module, "test_outputs", [])):
            if not out:
                continue
            traj = out["traj"].cpu().numpy()
            mask = traj == traj[0]
            fig = trajectory_figure(
                t=out["t"].cpu().numpy()[mask],
                qdd_true=out["qdd_true"].cpu().numpy()[mask],
                qdd_pred=out["qdd_pred"].cpu().numpy()[mask],
                phi=out["phi"].cpu().numpy()[mask],
                title=f"test trajectory {int(traj[0]) % 1_000_000} (env {int(traj[0]) // 1_000_000}), rad/s²",
            )
            fig.canvas.draw()
            rgba = np.array(fig.canvas.buffer_rgba())  # (H, W, 4) uint8: the pixels savefig would encode
            plt.close(fig)
            for logger in self.loggers[k] if k < len(self.loggers) else []:
                if hasattr(logger.experiment, "add_image"):
                    image = np.ascontiguousarray(rgba[:, :, :3])
                    logger.experiment.add_image("test/qdd", image, global_step=trainer.current_epoch, dataformats="HWC")
            if self.filename and k < len(self.output_dirs):
                PIL.Image.fromarray(rgba).save(pathlib.Path(self.output_dirs[k]) / self.filename)
