"""Reading a checkpoint file with one clear error when it is missing, truncated or foreign."""

from __future__ import annotations

import os
import pathlib

import torch

from pgnn.errors import CheckpointError


def read_checkpoint(path: str | os.PathLike) -> dict:
    """The checkpoint dictionary at ``path`` (on the CPU).

    Raises:
        CheckpointError: naming the file, when it does not exist, cannot be unpickled
            (truncated or corrupt) or lacks the weights and hyper-parameters pgnn saves.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist")
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # torch raises RuntimeError, EOFError, UnpicklingError, ... for bad files
        raise CheckpointError(
            f"checkpoint {str(path)!r} cannot be read ({type(err).__name__}: {err}); the file is truncated or "
            "corrupt: delete it, or point to another checkpoint"
        ) from err
    if not isinstance(checkpoint, dict) or not {"state_dict", "hyper_parameters"} <= checkpoint.keys():
        raise CheckpointError(f"{str(path)!r} is not a pgnn checkpoint (it has no state_dict and hyper_parameters)")
    return checkpoint
