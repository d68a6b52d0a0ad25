"""A rendered frame of the scene mid-trajectory, so a dataset can be inspected at a glance.

Rendering runs in a child process: without a usable OpenGL backend some MuJoCo
backends abort the whole process (GLFW on a headless machine does on its second
attempt), and a missing preview must never take a generation or a training sweep down.
"""

from __future__ import annotations

import pathlib
import subprocess
import sys
import warnings

import numpy as np

from pgnn.data.scene import PREVIEW_CAMERA

_TIMEOUT_S = 120


def render_preview(scene_xml: pathlib.Path, arrays: dict[str, np.ndarray], path: pathlib.Path) -> bool:
    """Render the middle sample of the first trajectory of ``arrays`` to ``path`` (PNG).

    Args:
        scene_xml: the scene the data were simulated with.
        arrays: the dataset arrays (``q``, ``qd``, ``traj`` are used).
        path: where to write the PNG.

    Returns:
        True when written; False, with a warning, when no OpenGL backend is available
        (set ``MUJOCO_GL=egl`` or ``MUJOCO_GL=osmesa`` on a headless machine).
    """
    first = np.flatnonzero(arrays["traj"] == arrays["traj"][0])
    sample = first[len(first) // 2]
    state = ",".join(repr(float(x)) for x in np.concatenate([arrays["q"][sample], arrays["qd"][sample]]))
    try:
        done = subprocess.run(
            [sys.executable, "-m", "pgnn.data.preview", str(scene_xml), state, str(path)],
            capture_output=True,
            text=True,
            timeout=_TIMEOUT_S,
        )
        failure = None if done.returncode == 0 else (done.stderr.strip().splitlines() or ["no message"])[-1]
    except subprocess.TimeoutExpired:
        failure = f"the renderer did not finish within {_TIMEOUT_S} s"
    if failure is not None:
        warnings.warn(
            f"no preview.png: MuJoCo could not render ({failure}); "
            "set MUJOCO_GL=egl or MUJOCO_GL=osmesa to render on a headless machine",
            stacklevel=2,
        )
        return False
    return True


def _render(scene_xml: str, state: str, out: str) -> None:
    import mujoco

    model = mujoco.MjModel.from_xml_path(scene_xml)
    data = mujoco.MjData(model)
    values = np.array([float(x) for x in state.split(",")])
    data.qpos[:] = values[: model.nq]
    data.qvel[:] = values[model.nq :]
    mujoco.mj_forward(model, data)
    renderer = mujoco.Renderer(model, height=model.vis.global_.offheight, width=model.vis.global_.offwidth)
    try:
        renderer.update_scene(data, camera=PREVIEW_CAMERA)
        image = renderer.render()
    finally:
        renderer.close()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.imsave(out, image)


if __name__ == "__main__":
    _render(*sys.argv[1:4])
