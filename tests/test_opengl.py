"""With ``MUJOCO_GL=osmesa`` exported, as a headless user would, nothing but the preview child loads OpenGL.

(With OSMesa loaded, importing triton, which the default torch wheel ships, segfaults.)
"""

from __future__ import annotations

import os
import subprocess
import sys

from helpers.paths import REPO
from helpers.processes import HANG_GUARD_S, python_m

_GL_LIBRARIES = ("libOSMesa", "libEGL", "libGL.", "libGLX", "libglfw")


def _run(code: str, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code],
        cwd=REPO,
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(REPO), **env},
        timeout=HANG_GUARD_S,
    )


def test_pgnn_processes_load_no_opengl_library_and_keep_the_users_choice():
    done = _run(
        "import pgnn.data, triton, pgnn.train, pgnn.bench, os  # MuJoCo before triton: the order that crashed\n"
        "maps = open('/proc/self/maps').read().splitlines()\n"
        f"print(sorted({{m.rsplit('/', 1)[-1] for m in maps if any(k in m for k in {_GL_LIBRARIES!r})}}))\n"
        "print(os.environ['MUJOCO_GL'])",
        MUJOCO_GL="osmesa",
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.splitlines() == ["[]", "osmesa"]


def test_a_training_run_with_mujoco_gl_osmesa_exported(tmp_path, data_dir):
    done = python_m(
        "pgnn.train",
        "scenario.envs.flat_horizontal.n_trajectories=6",
        "scenario.envs.flat_horizontal.period_s=1",
        "trainer.max_epochs=1",
        f"paths.data_dir={data_dir}",
        f"paths.output_dir={tmp_path}",
        MUJOCO_GL="osmesa",
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert list(tmp_path.glob("train/flat/pgnn/seed0/*/results.json"))
