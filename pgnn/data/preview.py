"""A rendered frame of the scene mid-trajectory, so a dataset can be inspected at a glance."""

from __future__ import annotations

import pathlib
import warnings

import mujoco
import numpy as np

from pgnn.data.scene import PREVIEW_CAMERA, Scene


def render_preview(scene: Scene, arrays: dict[str, np.ndarray], path: pathlib.Path) -> bool:
    """Render the middle sample of the first trajectory to ``path`` (PNG).

    Returns:
        True when written; False (with a warning) when no OpenGL backend is available
        (set ``MUJOCO_GL=egl`` or ``MUJOCO_GL=osmesa`` on a headless machine).
    """
    first = np.flatnonzero(arrays["traj"] == arrays["traj"][0])
    sample = first[len(first) // 2]
    data = mujoco.MjData(scene.model)
    data.qpos[:] = arrays["q"][sample]
    data.qvel[:] = arrays["qd"][sample]
    mujoco.mj_forward(scene.model, data)
    try:
        height, width = scene.model.vis.global_.offheight, scene.model.vis.global_.offwidth
        renderer = mujoco.Renderer(scene.model, height=height, width=width)
    except Exception as err:  # the GL backends raise a variety of errors when unavailable
        warnings.warn(
            f"no preview.png: MuJoCo could not open an OpenGL context ({err}); "
            "set MUJOCO_GL=egl or MUJOCO_GL=osmesa to render headless",
            stacklevel=2,
        )
        return False
    try:
        renderer.update_scene(data, camera=PREVIEW_CAMERA)
        image = renderer.render()
    finally:
        renderer.close()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.imsave(path, image)
    return True
