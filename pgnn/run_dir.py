"""The one type that knows a run directory's layout, and the one scan that finds run directories.

A run directory, as ``python -m pgnn.train`` (one run, or one job of a sweep) leaves it::

    <run dir>/
      .hydra/config.yaml      the run's composed config (and hydra.yaml, overrides.yaml)
      train.log               the run's log
      attempt.json            the config hash of an attempt that started here (to resume a killed job)
      train.lock              held while a process trains here
      checkpoints/            best-<epoch>.ckpt, last.ckpt
      tensorboard/            TensorBoard logs (conf/logger)
      results.json            written last and atomically, only when the run succeeded (pgnn.results)
      rollouts.json           closed-loop rollouts of the run (python -m pgnn.rollouts)

Nothing else in pgnn spells these names: writers and readers ask a ``RunDir``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import shutil

import yaml
from omegaconf import DictConfig, OmegaConf

from pgnn import results as fmt
from pgnn.atomic import write_json_atomic
from pgnn.errors import CheckpointError, ConfigError

HYDRA_DIR = ".hydra"
CONFIG_FILE = pathlib.Path(HYDRA_DIR) / "config.yaml"
ATTEMPT_FILE = "attempt.json"
LOCK_FILE = "train.lock"
LOG_FILE = "train.log"
CHECKPOINTS_DIR = "checkpoints"
LAST_CHECKPOINT = "last.ckpt"
# What a job leaves before it has any result of its own (removed again when it fails to start).
_BOOKKEEPING = {HYDRA_DIR, LOG_FILE, ATTEMPT_FILE, LOCK_FILE}


@dataclasses.dataclass(frozen=True)
class RunDir:
    """A run directory: where each of its files is, and the checks that read them."""

    path: pathlib.Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "path", pathlib.Path(self.path))

    @classmethod
    def of_checkpoint(cls, checkpoint: pathlib.Path) -> RunDir | None:
        """The run directory that holds ``checkpoint`` (``<run>/checkpoints/x.ckpt``); None elsewhere."""
        parent = pathlib.Path(checkpoint).resolve().parent
        return cls(parent.parent) if parent.name == CHECKPOINTS_DIR else None

    # -- where things are ------------------------------------------------------------------------
    @property
    def results_file(self) -> pathlib.Path:
        return self.path / fmt.RESULTS_FILE

    @property
    def rollouts_file(self) -> pathlib.Path:
        return self.path / fmt.ROLLOUTS_FILE

    @property
    def config_file(self) -> pathlib.Path:
        return self.path / CONFIG_FILE

    @property
    def hydra_file(self) -> pathlib.Path:
        return self.path / HYDRA_DIR / "hydra.yaml"

    @property
    def attempt_file(self) -> pathlib.Path:
        return self.path / ATTEMPT_FILE

    @property
    def lock_file(self) -> pathlib.Path:
        return self.path / LOCK_FILE

    @property
    def checkpoints(self) -> pathlib.Path:
        return self.path / CHECKPOINTS_DIR

    @property
    def last_checkpoint(self) -> pathlib.Path:
        return self.checkpoints / LAST_CHECKPOINT

    # -- results ---------------------------------------------------------------------------------
    def read_results(self) -> dict | None:
        """results.json's content; None when missing or unreadable."""
        return fmt.load_json(self.results_file)

    def write_results(self, results: dict) -> dict:
        """Write results.json (atomically, JSON-safe); returns what was written."""
        return fmt.write_results(self.results_file, results)

    def finished_results(self, config_hash: str) -> dict | None:
        """The results of a run that already finished here with the same config, else None."""
        results = self.read_results()
        return results if fmt.is_finished(results, config_hash) else None

    # -- attempts (resuming a killed job) --------------------------------------------------------
    def write_attempt(self, config_hash: str) -> None:
        write_json_atomic(self.attempt_file, {"config_hash": config_hash})

    def previous_attempt(self, config_hash: str) -> str | None:
        """``last.ckpt`` of an interrupted attempt of the same config here (a killed sweep job)."""
        attempt = fmt.load_json(self.attempt_file)
        if attempt is None:
            return None
        last = self.last_checkpoint
        return str(last) if attempt.get("config_hash") == config_hash and last.is_file() else None

    def remove_if_no_result(self, output_root: pathlib.Path) -> None:
        """Delete this directory when it holds only a job's bookkeeping, and the parents this left empty
        (up to ``output_root``), so a failed start leaves nothing behind."""
        if not self.path.is_dir() or not {p.name for p in self.path.iterdir()} <= _BOOKKEEPING:
            return
        shutil.rmtree(self.path, ignore_errors=True)
        root = pathlib.Path(output_root).resolve()
        for parent in self.path.resolve().parents:
            if parent == root or root not in parent.parents:
                break
            try:
                parent.rmdir()  # only succeeds while empty
            except OSError:
                break

    # -- checkpoints -----------------------------------------------------------------------------
    def checkpoint_file(self, results: dict) -> pathlib.Path | None:
        """The run's tested checkpoint (None for a baseline): its own ``checkpoints/<name>``, else where results say.

        The directory's own copy first: results.json holds the absolute path the checkpoint was written to,
        which a sweep directory moved or copied after training no longer has; a resumed run's checkpoints stay
        in the directory it resumed from, which the path names.

        Raises:
            CheckpointError: a network run whose checkpoint is in neither place.
        """
        named = results.get("checkpoint") or ""
        if not named:
            return None
        own = self.checkpoints / pathlib.Path(named).name
        for candidate in (own, pathlib.Path(named)):
            if candidate.is_file():
                return candidate
        raise CheckpointError(
            f"run {self.path}: its checkpoint {named!r} ({fmt.RESULTS_FILE}) does not exist, nor does "
            f"{own}; re-run the job or restore the file"
        )

    # -- rollouts --------------------------------------------------------------------------------
    def read_rollouts(self, results: dict) -> tuple[dict | None, str | None]:
        """rollouts.json when it belongs to ``results``, and why not when there is one that does not.

        Returns:
            (rollouts, None), (None, None) without a rollouts.json, or (None, the reason it is not used).
        """
        if not self.rollouts_file.is_file():
            return None, None
        try:
            rollouts = json.loads(self.rollouts_file.read_text())
        except (OSError, ValueError) as err:
            return None, f"unreadable ({err})"
        problem = fmt.rollouts_problem(rollouts, results)
        return (None, problem) if problem is not None else (rollouts, None)

    def rollouts_up_to_date(self, results: dict, settings: dict) -> bool:
        """Whether rollouts.json holds rollouts of this result's checkpoint and config with these settings."""
        existing = fmt.load_json(self.rollouts_file)
        return (
            existing is not None
            and existing.get("format_version") == fmt.ROLLOUTS_FORMAT_VERSION
            and existing.get("checkpoint") == (results.get("checkpoint") or "")
            and existing.get("config_hash") == results.get("config_hash")
            and existing.get("settings") == settings
        )

    def write_rollouts(self, rollouts: dict) -> None:
        write_json_atomic(self.rollouts_file, rollouts)

    # -- config ----------------------------------------------------------------------------------
    def has_config(self) -> bool:
        return self.config_file.is_file()

    def read_config(self) -> DictConfig:
        """The run's composed config, as saved (``.hydra/config.yaml``)."""
        return OmegaConf.load(self.config_file)

    def load_config(self) -> DictConfig:
        """The run's own config, its dataset root made absolute as the run saw it.

        ``paths.data_dir`` is relative to the directory training started in (Hydra's ``runtime.cwd``, in
        ``.hydra/hydra.yaml``), so the same datasets are found from any working directory.

        Raises:
            ConfigError: the config cannot be read.
        """
        try:
            cfg = self.read_config()
            data_dir = pathlib.Path(str(OmegaConf.select(cfg, "paths.data_dir", throw_on_missing=True)))
        except Exception as err:  # OmegaConf/YAML raise many types for a broken or foreign file
            raise ConfigError(f"run {self.path}: {CONFIG_FILE} cannot be read ({type(err).__name__}: {err})") from err
        if not data_dir.is_absolute():
            data_dir = pathlib.Path(self._training_cwd() or os.getcwd()) / data_dir
        cfg.paths.data_dir = str(data_dir)
        return cfg

    def _training_cwd(self) -> str | None:
        """``hydra.runtime.cwd`` of ``.hydra/hydra.yaml``, or None without one.

        A plain string: read with libyaml where PyYAML has it (a tenth of ``OmegaConf.load``'s time on this
        large file, which ``pgnn.rollouts`` reads for every run of a sweep).
        """
        if not self.hydra_file.is_file():
            return None
        with self.hydra_file.open() as f:
            hydra = yaml.load(f, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
        runtime = ((hydra if isinstance(hydra, dict) else {}).get("hydra") or {}).get("runtime") or {}
        return None if runtime.get("cwd") is None else str(runtime["cwd"])


def find_run_dirs(root: pathlib.Path) -> list[RunDir]:
    """Every directory under ``root`` (itself included) that holds a results.json, in the order of their paths."""
    return [RunDir(p.parent) for p in sorted(pathlib.Path(root).rglob(fmt.RESULTS_FILE))]


def find_job_dirs(root: pathlib.Path) -> list[RunDir]:
    """Every job directory under ``root`` that Hydra started (it holds ``.hydra/config.yaml``), in path order."""
    return [RunDir(p.parent.parent) for p in sorted(pathlib.Path(root).rglob(str(CONFIG_FILE)))]
