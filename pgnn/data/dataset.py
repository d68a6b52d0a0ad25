"""Generated datasets on disk: one directory per environment and generation-config hash.

``<data_dir>/<env>-<hash>/`` holds ``data.npz`` (the ``SAMPLE_FIELDS`` arrays),
``meta.json`` (config, versions, per-trajectory statistics, checksum of data.npz),
``scene.xml`` and ``preview.png``. A directory is only ever created by renaming a
finished temporary directory into place, under a per-dataset file lock, so a killed or
concurrent generation never leaves something a later run would read as complete.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import logging
import multiprocessing
import os
import pathlib
import shutil
import sys
import time
import uuid
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed

import mujoco
import numpy as np
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from pgnn import locks
from pgnn.atomic import write_json_atomic
from pgnn.data.validation import validate_env, validate_workers
from pgnn.sim import (
    SAMPLE_FIELDS,
    Circle,
    Scene,
    build_scene,
    plan_joint_path,
    render_preview,
    rollouts,
    sample_circles,
    step_counts,
)

# bump when the meaning or layout of the stored arrays changes (3: settling phase, *_true; 4: minv_a)
FORMAT_VERSION = 4
DATA_FILE = "data.npz"
META_FILE = "meta.json"
SCENE_FILE = "scene.xml"
PREVIEW_FILE = "preview.png"
# Trajectories one process simulates in lockstep (one controller call per step for all): 12 and 30 ran a
# trajectory-step in 24.4 and 22.0 us against 47.5 alone (docs/performance.md); more buys little and
# coarsens the progress bar.
LOCKSTEP_TRAJECTORIES = 10

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class Dataset:
    """A loaded dataset: arrays keyed as ``SAMPLE_FIELDS``, its directory, metadata and config hash."""

    arrays: dict[str, np.ndarray]
    path: pathlib.Path
    meta: dict
    hash: str


def resolve_data_dir(data_dir: str | os.PathLike | None) -> pathlib.Path:
    """The dataset root: the given path, else ``$PGNN_DATA_DIR``, else ``outputs/datasets`` (absolute)."""
    chosen = data_dir or os.environ.get("PGNN_DATA_DIR") or "outputs/datasets"
    return pathlib.Path(chosen).expanduser().resolve()


def config_hash(env_cfg: DictConfig) -> str:
    """Hash of everything that determines the data: the env config and the software that simulates it.

    ``excitation=none`` (or no ``excitation`` node) is left out: it changes nothing in the data, and
    every dataset made before excitation existed keeps its hash. Any other excitation is hashed.
    """
    import mujoco_menagerie

    robot = mujoco_menagerie.get(env_cfg.robot.menagerie_name)
    env = OmegaConf.to_container(env_cfg, resolve=True)
    if excitation_name(env_cfg) == "none":
        env.pop("excitation", None)
    payload = {
        "format_version": FORMAT_VERSION,
        "env": env,
        "mujoco": mujoco.__version__,
        "menagerie_model": robot.oid,
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:12]


def excitation_name(env_cfg: DictConfig) -> str:
    """The env's excitation (``conf/excitation/``): ``none`` when it has no ``excitation`` node."""
    return str(OmegaConf.select(env_cfg, "excitation.name", default="none"))


def dataset_dir(env_cfg: DictConfig, data_dir: str | os.PathLike | None = None) -> pathlib.Path:
    """Where the dataset for ``env_cfg`` lives (whether or not it exists yet)."""
    return resolve_data_dir(data_dir) / f"{env_cfg.name}-{config_hash(env_cfg)}"


def load_dataset(env_cfg: DictConfig, *, data_dir: str | os.PathLike | None = None, workers: int = 1) -> Dataset:
    """The dataset for ``env_cfg``: read from the cache, or generated (and cached) when missing or corrupt.

    Args:
        env_cfg: the composed ``env`` config node.
        data_dir: dataset root; defaults to ``$PGNN_DATA_DIR`` or ``outputs/datasets``.
        workers: processes used to simulate trajectories (results do not depend on it).
    """
    validate_env_config(env_cfg, workers=workers)
    target = dataset_dir(env_cfg, data_dir)
    cached = _read_if_valid(target)
    if cached is not None:
        log.info("using the cached dataset %s", target)
        return cached
    target.parent.mkdir(parents=True, exist_ok=True)
    with _lock(target):
        cached = _read_if_valid(target)  # another process may have finished it while we waited
        if cached is not None:
            log.info("using the dataset %s, which another process generated meanwhile", target)
            return cached
        _discard(target)
        _remove_stale_temporaries(target)
        log.info(
            "generating %s (regime %s, excitation %s): %d trajectories of %g s with %d worker(s) into %s",
            env_cfg.name,
            env_cfg.regime,
            excitation_name(env_cfg),
            int(env_cfg.n_trajectories),
            float(env_cfg.period_s),
            workers,
            target,
        )
        _generate_into(target, env_cfg, workers)
    dataset = _read_if_valid(target)
    if dataset is None:
        raise RuntimeError(f"{target} failed its checksum right after generation")
    return dataset


def validate_env_config(env_cfg: DictConfig, *, workers: int = 1, key_prefix: str = "env") -> None:
    """Raise ConfigError for generation settings that cannot work, before any simulation.

    ``key_prefix`` is where ``env_cfg`` sits in the user's config, for the message.
    """
    validate_workers(workers)
    validate_env(env_cfg, key_prefix=key_prefix)
    step_counts(env_cfg.sim, float(env_cfg.period_s), key_prefix=key_prefix)


def _generate_into(target: pathlib.Path, env_cfg: DictConfig, workers: int) -> None:
    started = time.perf_counter()
    scene = build_scene(env_cfg)
    circles = sample_circles(
        env_cfg.circle, plane=scene.plane, n_trajectories=int(env_cfg.n_trajectories), seed=int(env_cfg.seed)
    )
    log.info("planning %d circles (inverse kinematics), then simulating them", len(circles))
    results = _plan_and_simulate(scene, env_cfg, circles, workers)
    arrays = {k: np.concatenate([r[0][k] for r in results]) for k in SAMPLE_FIELDS}
    stats = [r[1] for r in results]

    staging = target.parent / f".tmp-{target.name}-{uuid.uuid4().hex[:8]}"
    staging.mkdir()
    try:
        np.savez(staging / DATA_FILE, **arrays)
        (staging / SCENE_FILE).write_text(scene.xml)
        preview = render_preview(staging / SCENE_FILE, arrays, staging / PREVIEW_FILE)
        meta = _metadata(env_cfg, target, circles, stats, arrays, workers, time.perf_counter() - started, preview)
        meta["data_sha256"] = _sha256(staging / DATA_FILE)
        write_json_atomic(staging / META_FILE, meta)
        os.replace(staging, target)
        log.info("wrote %s in %.1f s (preview: %s)", target, time.perf_counter() - started, "yes" if preview else "no")
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _plan_and_simulate(scene: Scene, env_cfg, circles: list[Circle], workers: int) -> list:
    """IK-plan every circle, then simulate them, in this process or in ``workers`` processes.

    All planning finishes before any simulation starts, so a target out of reach fails
    (naming its trajectory) before the long part.
    """
    progress = tqdm(total=len(circles), desc=f"generating {env_cfg.name}", unit="traj", file=sys.stderr)
    chunks = _lockstep_chunks(len(circles), workers)
    with progress:
        if workers == 1:
            plans = [plan_joint_path(scene, c, env_cfg) for c in circles]
            results = []
            for chunk in chunks:
                results += rollouts(scene, [circles[i] for i in chunk], env_cfg, plans=[plans[i] for i in chunk])
                progress.update(len(chunk))
            return results
        container = OmegaConf.to_container(env_cfg, resolve=True)
        # spawn, not fork: the caller may already hold torch or OpenGL state that forking would copy.
        with (
            _spawnable_start_method(),
            ProcessPoolExecutor(
                max_workers=workers,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_init_worker,
                initargs=(container,),
            ) as pool,
        ):
            plans = list(pool.map(_worker_plan, circles))
            futures = {
                pool.submit(_worker_rollouts, [circles[i] for i in chunk], [plans[i] for i in chunk]): chunk
                for chunk in chunks
            }
            results: list = [None] * len(circles)
            for future in as_completed(futures):
                chunk = futures[future]
                for i, result in zip(chunk, future.result(), strict=True):
                    results[i] = result
                progress.update(len(chunk))
    return results


def _lockstep_chunks(n_circles: int, workers: int) -> list[range]:
    """The circles' indices in the groups a process simulates in lockstep: at most ``LOCKSTEP_TRAJECTORIES``,
    and at least two groups per worker (so the progress bar moves and the workers end close together)."""
    size = max(1, min(LOCKSTEP_TRAJECTORIES, -(-n_circles // (2 * workers))))
    return [range(i, min(i + size, n_circles)) for i in range(0, n_circles, size)]


@contextlib.contextmanager
def _spawnable_start_method():
    """Make this process's default start method one a spawned child can set while the pool starts.

    A spawn child sets its parent's default start method as it starts. In a joblib/loky worker
    (a ``hydra/launcher=joblib`` sweep) that is ``"loky"``, which a plain child does not know
    ("cannot find context for 'loky'"), so ``workers > 1`` failed there.
    """
    current = multiprocessing.get_start_method(allow_none=True)
    if current is None or current in multiprocessing.get_all_start_methods():
        yield
        return
    multiprocessing.set_start_method("spawn", force=True)
    try:
        yield
    finally:
        multiprocessing.set_start_method(current, force=True)


_WORKER: dict = {}


def _init_worker(env_container: dict) -> None:
    env_cfg = OmegaConf.create(env_container)
    _WORKER["env_cfg"] = env_cfg
    _WORKER["scene"] = build_scene(env_cfg)


def _worker_plan(circle: Circle):
    return plan_joint_path(_WORKER["scene"], circle, _WORKER["env_cfg"])


def _worker_rollouts(circles: list[Circle], plans: list):
    return rollouts(_WORKER["scene"], circles, _WORKER["env_cfg"], plans=plans)


def _metadata(env_cfg, target, circles, stats, arrays, workers, seconds, preview) -> dict:
    import mujoco_menagerie

    robot = mujoco_menagerie.get(env_cfg.robot.menagerie_name)
    per_traj = [
        {"index": c.index, "radius": c.radius, "centre": c.centre.round(6).tolist(), **s}
        for c, s in zip(circles, stats, strict=True)
    ]
    return {
        "format_version": FORMAT_VERSION,
        "env": env_cfg.name,
        "regime": env_cfg.regime,
        "excitation": excitation_name(env_cfg),
        "hash": target.name.rsplit("-", 1)[1],
        "config": OmegaConf.to_container(env_cfg, resolve=True),
        "versions": {
            "mujoco": mujoco.__version__,
            "mujoco_menagerie": mujoco_menagerie.__version__,
            "menagerie_commit": mujoco_menagerie.commit(),
            "menagerie_model_oid": robot.oid,
            "menagerie_root": os.environ.get("MENAGERIE_ROOT"),
            "numpy": np.__version__,
        },
        "n_trajectories": len(circles),
        "n_samples": len(arrays["t"]),
        "keys": {k: list(arrays[k].shape[1:]) for k in SAMPLE_FIELDS},
        "contact_fraction": float(np.mean(arrays["phi"])),
        "trajectories": per_traj,
        "generation": {"workers": workers, "seconds": round(seconds, 3), "preview": preview},
    }


def _read_if_valid(target: pathlib.Path) -> Dataset | None:
    meta_path, data_path = target / META_FILE, target / DATA_FILE
    if not meta_path.is_file():
        return None
    try:
        meta = json.loads(meta_path.read_text())
        if not data_path.is_file() or _sha256(data_path) != meta.get("data_sha256"):
            raise ValueError("data.npz does not match the checksum in meta.json")
        with np.load(data_path) as npz:
            arrays = {k: npz[k] for k in SAMPLE_FIELDS}
    except (ValueError, KeyError, OSError, EOFError) as err:
        warnings.warn(f"cached dataset {target} is corrupt ({err}); regenerating it", stacklevel=3)
        return None
    return Dataset(arrays=arrays, path=target, meta=meta, hash=meta["hash"])


def _discard(target: pathlib.Path) -> None:
    """Remove a corrupt dataset directory (renamed first, so no reader sees it half-deleted)."""
    if target.exists():
        trash = target.parent / f".trash-{target.name}-{uuid.uuid4().hex[:8]}"
        os.replace(target, trash)
        shutil.rmtree(trash, ignore_errors=True)


def _remove_stale_temporaries(target: pathlib.Path) -> None:
    # Only called under the dataset's lock: any temporary directory for it belongs to a dead process.
    for stale in target.parent.glob(f".tmp-{target.name}-*"):
        shutil.rmtree(stale, ignore_errors=True)


def _lock(target: pathlib.Path):
    """The dataset's lock (held while it is generated; a second process waits for it)."""
    locks_dir = target.parent / ".locks"
    locks_dir.mkdir(exist_ok=True)
    return locks.exclusive(locks_dir / f"{target.name}.lock", wait=True)


def _sha256(path: pathlib.Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()
